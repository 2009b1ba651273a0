"""Attempt records of a suite run, written atomically after every attempt so a run resumes."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from langservo.atomic import write_json_atomic

__all__ = ["AttemptLog", "write_json_atomic"]


class AttemptLog:
    """The list of attempts in `results.json`; each record is a dict with at least
    `task`, `perception`, `attempt`, `success` and `reason`."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.records: list[dict[str, Any]] = []
        if self.path.exists():
            try:
                data = json.loads(self.path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise ValueError(
                    f"{self.path} is not valid JSON ({exc}); move it away to start a fresh run"
                ) from exc
            if not isinstance(data, list):
                raise ValueError(f"{self.path} should hold a list of attempts, found {type(data).__name__}")
            self.records = data

    def attempts(self, task: str, perception: str) -> list[dict[str, Any]]:
        """Finished attempts of one target under one perception mode, in order."""
        found = [r for r in self.records if r["task"] == task and r["perception"] == perception]
        return sorted(found, key=lambda r: r["attempt"])

    def successes(self, task: str, perception: str) -> list[bool]:
        return [bool(r["success"]) for r in self.attempts(task, perception)]

    def append(self, record: dict[str, Any]) -> None:
        missing = {"task", "perception", "attempt", "success", "reason"} - record.keys()
        if missing:
            raise ValueError(f"attempt record lacks {sorted(missing)}")
        self.records.append(record)
        write_json_atomic(self.path, self.records)

    def perceptions(self) -> list[str]:
        return sorted({r["perception"] for r in self.records})

    def tasks(self, perception: str) -> Iterable[str]:
        return sorted({r["task"] for r in self.records if r["perception"] == perception})
