"""The one rule for a package's names: `__init__.py` is a docstring and, where the package exports names,
`langservo.lazy.lazy_exports` over an `_EXPORTS` table (name -> submodule) mirrored by a TYPE_CHECKING
import block. Importing a package then costs nothing until a name is used."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
import types
from pathlib import Path

import pytest

import langservo

ROOT = Path(langservo.__file__).parent
INITS = sorted(ROOT.rglob("__init__.py"))
PACKAGES = [".".join(("langservo", *p.parent.relative_to(ROOT).parts)) for p in INITS]
ALLOWED_IMPORTS = {"__future__", "typing", "langservo.lazy"}
ALLOWED_NAMES = {"_EXPORTS", "__all__", "__version__", "__getattr__", "__dir__"}


def _tree(package: str) -> ast.Module:
    return ast.parse(INITS[PACKAGES.index(package)].read_text(encoding="utf-8"))


def _exports(package: str) -> dict[str, str]:
    module = importlib.import_module(package)
    return dict(getattr(module, "_EXPORTS", {}))


def _assigned(node: ast.stmt) -> set[str]:
    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
    names: set[str] = set()
    for t in targets:
        names |= {e.id for e in (t.elts if isinstance(t, ast.Tuple) else [t]) if isinstance(e, ast.Name)}
    return names


def test_every_package_is_found():
    assert {"langservo.pipeline", "langservo.sim", "langservo.geometry", "langservo.tasktable"} <= set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_init_holds_only_a_docstring_and_lazy_exports(package):
    body = _tree(package).body
    for i, node in enumerate(body):
        where = f"{package}/__init__.py line {node.lineno}"
        if i == 0 and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue  # the docstring
        if isinstance(node, ast.ImportFrom):
            assert node.module in ALLOWED_IMPORTS, f"{where}: import {node.module}; export it through _EXPORTS"
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            assert _assigned(node) <= ALLOWED_NAMES, f"{where}: define {_assigned(node)} in a submodule"
        elif isinstance(node, ast.If):
            assert ast.unparse(node.test) == "TYPE_CHECKING", f"{where}: only `if TYPE_CHECKING:` blocks"
        else:
            pytest.fail(f"{where}: {type(node).__name__} in __init__.py; move it to a submodule")


@pytest.mark.parametrize("package", [p for p in PACKAGES if _exports(p)])
def test_type_checking_imports_mirror_the_export_table(package):
    module = importlib.import_module(package)
    assert module.__all__ == sorted(module._EXPORTS)
    seen: dict[str, str] = {}
    for node in ast.walk(_tree(package)):
        if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom) and imp.level == 1, ast.unparse(imp)
                seen.update({alias.name: imp.module for alias in imp.names})
    assert seen == module._EXPORTS


@pytest.mark.parametrize("package", [p for p in PACKAGES if _exports(p)])
def test_every_exported_name_resolves_to_its_submodules_object(package):
    # Imported submodules are bound on the package under their own names: a name must survive that.
    pytest.importorskip("torch")
    pytest.importorskip("pybullet")
    module = importlib.import_module(package)
    for sub in set(module._EXPORTS.values()):
        importlib.import_module(f"{package}.{sub}")
    for name, sub in module._EXPORTS.items():
        value = getattr(module, name)
        assert not isinstance(value, types.ModuleType), f"{package}.{name} is a module"
        assert value is getattr(sys.modules[f"{package}.{sub}"], name)
        assert name in dir(module)


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        importlib.import_module("langservo.geometry").NoSuchName  # noqa: B018


def test_importing_every_package_imports_no_heavy_library():
    code = ("import importlib, sys\n"
            f"for p in {PACKAGES!r}: importlib.import_module(p)\n"
            "heavy = [m for m in ('torch', 'transformers', 'pybullet', 'cv2', 'matplotlib') if m in sys.modules]\n"
            "assert not heavy, heavy")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
