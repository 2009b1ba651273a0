"""Lazy package namespaces (PEP 562): a package's public names are imported on first access.

Every ``langservo`` call imports each package's ``commands`` module to register its arguments; with
eager ``__init__`` files that alone pulled in torch, transformers and OpenCV before
``--help`` printed. A package lists its names and the submodule of each instead:

    __getattr__, __dir__ = lazy_exports(__name__, {"CLIPU2Net": "model", ...})
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """Module-level ``__getattr__`` and ``__dir__`` for ``package`` whose public names (keys) live in
    the given submodules (values, relative names)."""

    # Importing a submodule binds it on its package under its own name, over a lazy name spelled the
    # same (geometry's `homogeneous`); such a name is bound now, so it stays the submodule's object.
    for name, module in exports.items():
        if name == module:
            setattr(sys.modules[package], name, getattr(importlib.import_module(f".{module}", package), name))

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        setattr(sys.modules[package], name, value)  # later look-ups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
