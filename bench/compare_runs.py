"""Attempt-by-attempt comparison of two suite runs (for example before and after a refactoring).

Reads every `results.jsonl` (and older `results.json`) under each folder, keys the attempts by (task,
perception, attempt) and prints the attempts whose outcome differs, then those whose record differs in
anything but wall time, commit, video path, traceback and timings (which differ between any two runs).
Exit status 1 when an outcome differs or an attempt is in one run only.

    python bench/compare_runs.py BEFORE_DIR AFTER_DIR [--fields]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from langservo.pipeline.results import LEGACY_NAME, LOG_NAME, AttemptLog

IGNORED = frozenset({"duration_s", "commit", "video", "traceback", "timings"})
Key = tuple[str, str, int]


def load_attempts(folder: Path) -> dict[Key, dict[str, Any]]:
    """Every attempt record under `folder` (the run folder and its workers'), by (task, perception, attempt)."""
    folders = sorted({p.parent for name in (LOG_NAME, LEGACY_NAME) for p in folder.glob(f"**/{name}")})
    if not folders:
        raise SystemExit(f"{folder}: no results.jsonl under it (give a `langservo suite --out` folder)")
    return {(r["task"], r["perception"], int(r["attempt"])): r
            for d in folders for r in AttemptLog.for_folder(d).records}


def _strip(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in IGNORED}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def differences(a: Any, b: Any, path: str = "") -> Iterator[str]:
    """The paths at which two stripped records differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            yield from differences(a.get(k), b.get(k), f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differences(x, y, f"{path}[{i}]")
    elif a != b:
        yield f"{path}: {str(a)[:60]} -> {str(b)[:60]}"


def compare(before: dict[Key, dict], after: dict[Key, dict], fields: bool) -> tuple[int, int, list[str]]:
    """(outcome differences, record differences, report lines)."""
    lines, outcomes, records = [], 0, 0
    for key in sorted(set(before) | set(after)):
        a, b = before.get(key), after.get(key)
        if a is None or b is None:
            outcomes += 1
            lines.append(f"only in {'after' if a is None else 'before'}: {key}")
            continue
        if a["success"] != b["success"]:
            outcomes += 1
            lines.append(f"outcome {key}: {a['success']} -> {b['success']} ({b.get('reason')})")
        diff = list(differences(_strip(a), _strip(b)))
        if diff:
            records += 1
            if fields:
                lines.append(f"record {key}: " + "; ".join(diff)[:400])
    return outcomes, records, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--fields", action="store_true", help="also list the differing fields of each record")
    args = ap.parse_args(argv)
    before, after = load_attempts(args.before), load_attempts(args.after)
    outcomes, records, lines = compare(before, after, args.fields)
    print("\n".join(lines + [f"attempts: {len(before)} before, {len(after)} after; outcomes differing: "
                             f"{outcomes}; records differing beyond timing: {records}"]))
    return 1 if outcomes else 0


if __name__ == "__main__":
    sys.exit(main())
