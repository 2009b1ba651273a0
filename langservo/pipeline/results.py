"""The attempt log of a suite run: JSON Lines, one finished attempt per line, appended and fsynced.

    log = AttemptLog.for_folder(out_dir)      # OUT/results.jsonl (or an older OUT/results.json)
    log.append(record)                        # one line, flushed to disk before it returns

An append never rewrites what is there, so a crash or a kill loses at most the attempt being written:
a torn last line (the write was cut off) is dropped on reading and cut away before the next append.
Folders written before the JSON Lines log hold `results.json` (one JSON list); they are read as they
are, and the first append into such a folder copies their attempts into `results.jsonl` first.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from langservo.atomic import _jsonable, write_json_atomic, write_text_atomic

__all__ = ["LOG_NAME", "LEGACY_NAME", "AttemptLog", "RunFolderError", "write_json_atomic", "write_log"]

LOG_NAME = "results.jsonl"
LEGACY_NAME = "results.json"  # the format before the JSON Lines log (a list); read, never appended to
REQUIRED: dict[str, type | tuple[type, ...]] = {"task": str, "perception": str, "attempt": int,
                                                  "success": bool, "reason": str}


class RunFolderError(ValueError):
    """A run folder cannot be used as it is (damaged log, other settings, another run holds it)."""


def _check_record(record: Any, where: str) -> dict[str, Any]:
    """`record` when it is an attempt (a dict with the required keys of the right types), else
    RunFolderError naming `where`."""
    if not isinstance(record, dict):
        raise RunFolderError(f"{where} is a {type(record).__name__}, not an attempt record (a JSON object)")
    missing = sorted(REQUIRED.keys() - record.keys())
    if missing:
        raise RunFolderError(f"{where} lacks {', '.join(missing)}")
    for key, kind in REQUIRED.items():
        value = record[key]
        # bool is an int in Python: an attempt number of `true` is not a number
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise RunFolderError(f"{where} has {key}={value!r}, which should be of type {kind.__name__}")
    return record


def _read_record(record: Any, path: Path, where: str) -> dict[str, Any]:
    try:
        return _check_record(record, where)
    except RunFolderError as exc:
        raise _damaged(path, str(exc)) from None


def _damaged(path: Path, what: str) -> RunFolderError:
    return RunFolderError(f"{path}: {what}. The attempt log is damaged: restore it from a copy, or move it "
                          "away to start the run afresh")


def _line(record: dict[str, Any]) -> str:
    return json.dumps(record, default=_jsonable, separators=(",", ":")) + "\n"


def write_log(path: Path | str, records: Sequence[dict[str, Any]]) -> Path:
    """Write a whole JSON Lines log at once, atomically (a merge, a migration)."""
    for i, r in enumerate(records):
        _check_record(r, f"attempt {i + 1}")
    return write_text_atomic(path, "".join(_line(r) for r in records))


class AttemptLog:
    """The attempts of one run folder; each record is a dict with at least `task`, `perception`,
    `attempt`, `success` and `reason`. `path` is the JSON Lines log; `legacy` an older `results.json`
    read when there is no log yet."""

    def __init__(self, path: Path | str, legacy: Path | str | None = None):
        self.path = Path(path)
        self.legacy = None if legacy is None else Path(legacy)
        self.records: list[dict[str, Any]] = []
        self._valid_bytes: int | None = None  # where a torn last line starts (cut before appending)
        self._migrate = False
        self._newline = False
        if self.path.exists():
            self._read_lines()
        elif self.legacy is not None and self.legacy.exists():
            self.records = _read_legacy(self.legacy)
            self._migrate = bool(self.records)

    @classmethod
    def for_folder(cls, folder: Path | str) -> "AttemptLog":
        folder = Path(folder)
        return cls(folder / LOG_NAME, legacy=folder / LEGACY_NAME)

    def _read_lines(self) -> None:
        data = self.path.read_bytes()
        *complete, tail = data.split(b"\n")  # every record ends in a newline; `tail` is what follows the last
        for no, raw in enumerate(complete, 1):
            if not raw.strip():
                continue
            try:
                record = json.loads(raw)
            except ValueError as exc:
                raise _damaged(self.path, f"line {no} is not JSON ({exc})") from exc
            self.records.append(_read_record(record, self.path, f"line {no}"))
        if tail.strip():
            try:
                record = json.loads(tail)
            except ValueError:
                # torn: the process died while writing this attempt, which therefore never finished
                self._valid_bytes = len(data) - len(tail)
                return
            self.records.append(_read_record(record, self.path, f"line {len(complete) + 1}"))
            self._newline = True  # written but for its newline: keep it, end it before the next line

    def attempts(self, task: str, perception: str) -> list[dict[str, Any]]:
        """Finished attempts of one target under one perception mode, in order."""
        found = [r for r in self.records if r["task"] == task and r["perception"] == perception]
        return sorted(found, key=lambda r: r["attempt"])

    def successes(self, task: str, perception: str) -> list[bool]:
        return [bool(r["success"]) for r in self.attempts(task, perception)]

    def append(self, record: dict[str, Any]) -> None:
        """Add one attempt: one line appended and fsynced (it is on disk when this returns)."""
        missing = REQUIRED.keys() - record.keys()
        if missing:
            raise ValueError(f"attempt record lacks {sorted(missing)}")
        _check_record(record, "the attempt record")
        line = _line(record).encode("utf-8")
        if self._migrate:
            write_log(self.path, self.records)
            self._migrate = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)  # the umask decides the mode
        try:
            if self._valid_bytes is not None:
                os.ftruncate(fd, self._valid_bytes)
                self._valid_bytes = None
            if self._newline:
                line = b"\n" + line
                self._newline = False
            while line:  # a regular file takes it in one write but for a full disk or a signal
                line = line[os.write(fd, line):]
            os.fsync(fd)
        finally:
            os.close(fd)
        self.records.append(record)

    def perceptions(self) -> list[str]:
        return sorted({r["perception"] for r in self.records})

    def tasks(self, perception: str) -> Iterable[str]:
        return sorted({r["task"] for r in self.records if r["perception"] == perception})


def _read_legacy(path: Path) -> list[dict[str, Any]]:
    """The attempts of an older `results.json` (a JSON list), checked record by record."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _damaged(path, f"not valid JSON ({exc})") from exc
    if not isinstance(data, list):
        raise _damaged(path, f"should hold a list of attempts, found a {type(data).__name__}")
    return [_read_record(r, path, f"attempt {i + 1}") for i, r in enumerate(data)]
