"""Atomic file writes: a temporary file in the target's folder, then `os.replace`.

Readers never see a half-written file, and an interrupted run leaves the previous version intact.
`mkstemp` makes its file 0600; `replace_into` gives it the mode any new file gets (0666 less the
umask, usually 0644) before it takes the target's name, so that results are readable by others as
the files written directly beside them are.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


def file_mode() -> int:
    """The mode a newly created file gets: 0o666 less the process umask."""
    try:  # Linux shows the umask without changing it (os.umask can only be read by setting it)
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def replace_into(tmp: Path | str, path: Path | str) -> Path:
    """Give the temporary file `tmp` the usual new-file mode and move it onto `path`."""
    os.chmod(tmp, file_mode())
    os.replace(tmp, path)
    return Path(path)


def write_text_atomic(path: Path | str, text: str) -> Path:
    """Write `text` (UTF-8) to `path`, creating its folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        replace_into(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _jsonable(value: Any) -> Any:
    """numpy scalars and arrays to plain JSON."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_json_atomic(path: Path | str, data: Any, sort_keys: bool = False) -> Path:
    """Write `data` as indented JSON (numpy values converted) to `path`; returns the path."""
    return write_text_atomic(path, json.dumps(data, indent=2, sort_keys=sort_keys, default=_jsonable) + "\n")


def write_atomic_with(path: Path | str, save: Callable[[str], Any]) -> Path:
    """Atomically write what ``save(tmp_path)`` writes (e.g. torch.save, safetensors' save_file) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        save(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
