"""A suite run folder: one run at a time (a lock), and the settings its numbers were measured under.

    with RunFolder(out_dir) as folder:      # refuses at once if another process holds out_dir
        log = AttemptLog.for_folder(out_dir)
        folder.check_settings(RunSettings.of(config), has_attempts=bool(log.records))  # same settings?

`run.json` records the settings that define the folder's numbers (`RunSettings`); a resume with other
settings is refused with the differences listed, so a table never claims settings its attempts were not
run under. A run over several seeds keeps one folder (and one `run.json`) per seed.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from langservo.atomic import write_json_atomic
from langservo.pipeline.results import RunFolderError

# Suite runs go to the git-ignored runs/ by default: only the runs behind the committed table are
# copied into docs/results/runs, so a clone does not carry every run made.
DEFAULT_SUITE_OUT = Path("runs") / "suite" / "latest"
LOCK_NAME = ".lock"
SETTINGS_NAME = "run.json"
_PACKAGE = Path(__file__).resolve().parents[1]  # langservo/


def _hash_files(files: list[Path], root: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(files):
        h.update(str(f.relative_to(root)).encode() + b"\0")
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()[:16]


def code_fingerprint() -> str:
    """Hash of the package's code and task table (what decides an attempt besides its settings); unlike a
    commit id it ignores documentation commits and sees uncommitted edits."""
    files = [p for ext in ("*.py", "*.csv") for p in _PACKAGE.rglob(ext) if "__pycache__" not in p.parts]
    return _hash_files(files, _PACKAGE)


def model_fingerprint(model_dir: str | Path | None) -> str:
    """Hash of a checkpoint folder's files (None: the built-in model)."""
    folder = Path(model_dir) if model_dir is not None else _PACKAGE / "segmentation" / "builtin"
    if not folder.is_dir():
        return "missing"
    return _hash_files([p for p in folder.iterdir() if p.is_file()], folder)


@dataclass(frozen=True)
class RunSettings:
    """What defines a run folder's numbers. `model` is the model fingerprint (None without model
    perception); `code` the code fingerprint."""

    perceptions: tuple[str, ...]
    seed: int
    image_size: int
    attempts: int
    planner: str
    dtype: str | None
    model: str | None
    code: str
    perception_latency: float | None = None  # emulated segmenter latency (simulated s)
    background: bool = False  # segmenter in the background, tracked in between

    @classmethod
    def of(cls, config: Any) -> "RunSettings":
        """The settings of a `SuiteConfig`."""
        uses_model = "model" in config.perceptions
        return cls(perceptions=tuple(sorted(config.perceptions)), seed=config.seed, image_size=config.image_size,
                   attempts=config.attempts, planner=config.planner, dtype=config.dtype if uses_model else None,
                   model=model_fingerprint(config.model_dir) if uses_model else None, code=code_fingerprint(),
                   perception_latency=getattr(config, "perception_latency", None),
                   background=bool(getattr(config, "background", False)))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["perceptions"] = list(self.perceptions)
        return d

    def differences(self, recorded: dict[str, Any]) -> list[str]:
        """`name: recorded -> now` for each setting that differs from `recorded`."""
        now = self.to_dict()
        # A setting added later is read from older records as its default.
        defaults = {f.name: f.default for f in dataclasses.fields(self) if f.default is not dataclasses.MISSING}
        was = {k: recorded.get(k, defaults.get(k)) for k in now}
        return [f"{k}: {was[k]!r} recorded, {v!r} now" for k, v in now.items() if was[k] != v]


class RunFolder:
    """Holds `folder`'s lock (fcntl.flock on `folder/.lock`, released by the kernel when the process
    dies) and checks or records its `run.json`. `info` is recorded beside the settings, not compared."""

    def __init__(self, folder: Path | str):
        self.folder = Path(folder)
        self._fd: int | None = None

    def __enter__(self) -> "RunFolder":
        if self.folder.exists() and not self.folder.is_dir():
            raise RunFolderError(f"{self.folder} is a file, not a run folder; choose another --out")
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()

    def _lock(self) -> None:
        path = self.folder / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            holder = path.read_text(encoding="utf-8", errors="replace").strip() or "unknown"
            raise RunFolderError(
                f"{self.folder} is in use by another suite run (PID {holder}); wait for it to finish "
                "or stop it, or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the last descriptor releases the flock
            self._fd = None

    def check_settings(self, settings: RunSettings, has_attempts: bool, info: dict[str, Any] | None = None,
                       allow_code_change: bool = False) -> None:
        """Record `settings` (and `info`, not compared) in run.json, or refuse when the folder's attempts
        were run under other ones (`allow_code_change`: all but the code the same is enough)."""
        path = self.folder / SETTINGS_NAME
        now = settings.to_dict()
        info = dict(info or {})
        if not path.is_file() and has_attempts:
            raise RunFolderError(
                f"{self.folder} holds attempts but no {SETTINGS_NAME} (written before runs recorded their "
                "settings), so a resume cannot check that they match; choose another --out")
        if path.is_file() and has_attempts:  # (no attempts: nothing to protect, the settings are new)
            try:
                recorded = json.loads(path.read_text(encoding="utf-8"))["settings"]
                if not isinstance(recorded, dict):
                    raise TypeError("settings is not an object")
            except (ValueError, KeyError, TypeError) as exc:
                raise RunFolderError(f"{path} is damaged ({exc}); restore it, or move the folder away to "
                                     "start the run afresh") from exc
            diffs = settings.differences(recorded)
            if diffs and allow_code_change and all(d.startswith("code:") for d in diffs):
                diffs = []
            if diffs:
                raise RunFolderError(
                    f"{self.folder} holds attempts run with other settings ({'; '.join(diffs)}); rerun with the "
                    "recorded settings to resume, or choose another --out"
                    + (" (or pass --allow-code-change to resume under changed code)"
                       if any(d.startswith("code:") for d in diffs) else ""))
            if recorded == now:
                return
            history = json.loads(path.read_text(encoding="utf-8")).get("code_history", [recorded.get("code")])
            info["code_history"] = [*history, now["code"]]
        write_json_atomic(path, {"settings": now, **info})
