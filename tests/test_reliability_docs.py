"""docs/reliability.md names real tests, and the package loads no pickle."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_test_named_in_reliability_md_exists():
    text = (ROOT / "docs" / "reliability.md").read_text(encoding="utf-8")
    named: list[tuple[str, str | None]] = []
    current = None
    for match in re.finditer(r"`(test_[a-z0-9_]+\.py)?(?:::(test_[a-z0-9_]+))?`", text):
        file, test = match.groups()
        if file:
            current = file
        if file or test:
            named.append((current, test))
    assert len(named) > 20
    for file, test in named:
        path = ROOT / "tests" / file
        assert path.is_file(), file
        if test:
            tree = ast.parse(path.read_text(encoding="utf-8"))
            names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
            assert test in names, f"{file}::{test} is named in docs/reliability.md but does not exist"


def test_no_pickle_is_loaded():
    """Weights through safetensors, torch files with weights_only=True, arrays without pickles."""
    unsafe = []
    for path in sorted((ROOT / "langservo").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        # The one allowed use of pickle: an Unpickler subclass whose find_class refuses what it does not
        # rebuild itself (the TorchScript archive reader reads tensors only).
        restricted = any(isinstance(n, ast.ClassDef) and any(ast.unparse(b) == "pickle.Unpickler" for b in n.bases)
                         and any(isinstance(f, ast.FunctionDef) and f.name == "find_class" for f in n.body)
                         for n in ast.walk(tree))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                mods = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) else [])
                if any(m and m.split(".")[0] in ("dill", "joblib", "cloudpickle") for m in mods) or (
                        any(m and m.split(".")[0] == "pickle" for m in mods) and not restricted):
                    unsafe.append(f"{path.name}:{node.lineno} imports a pickle module")
            if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
                continue
            owner = ast.unparse(node.func.value)
            kwargs = {k.arg: ast.unparse(k.value) for k in node.keywords}
            where = f"{path.relative_to(ROOT)}:{node.lineno}"
            if owner == "torch" and node.func.attr == "load" and kwargs.get("weights_only") != "True":
                unsafe.append(f"{where} torch.load without weights_only=True")
            if owner in ("np", "numpy") and node.func.attr == "load" and kwargs.get("allow_pickle") == "True":
                unsafe.append(f"{where} np.load(allow_pickle=True)")
            if owner == "pickle" and node.func.attr in ("load", "loads"):
                unsafe.append(f"{where} pickle.{node.func.attr} (unrestricted)")
            if owner == "yaml" and node.func.attr in ("load", "unsafe_load", "full_load"):
                unsafe.append(f"{where} yaml.{node.func.attr} (use yaml.safe_load)")
    assert not unsafe, unsafe
