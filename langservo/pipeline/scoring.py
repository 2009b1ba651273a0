"""The paper's scoring of the robot-control table.

Three attempts per target: success on the first try scores 1.0, after one failed attempt 0.5,
after two failed attempts 0.0 (whether or not the third succeeds). Rates are averaged over the
targets of a table row, and over all targets for the mode's average.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from langservo.tasktable import TaskRow

ATTEMPT_SCORES: tuple[float, ...] = (1.0, 0.5, 0.0)


def target_score(successes: Sequence[bool]) -> float:
    """Score of one target from its attempts in order (stop counting at the first success)."""
    for k, ok in enumerate(successes[: len(ATTEMPT_SCORES)]):
        if ok:
            return ATTEMPT_SCORES[k]
    return 0.0


def attempts_needed(successes: Sequence[bool], max_attempts: int = len(ATTEMPT_SCORES)) -> int:
    """How many attempts a target still needs: none after a success or after `max_attempts`."""
    if any(successes) or len(successes) >= max_attempts:
        return 0
    return max_attempts - len(successes)


def row_rates(rows: Iterable[TaskRow], scores: Mapping[str, float]) -> dict[int, float]:
    """Mean score per paper table row (1..12) over the targets that were run."""
    by_row: dict[int, list[float]] = {}
    for row in rows:
        if row.id in scores:
            by_row.setdefault(row.table_row, []).append(scores[row.id])
    return {r: sum(v) / len(v) for r, v in sorted(by_row.items())}


def average(scores: Mapping[str, float]) -> float:
    """Mean score over targets; 0.0 for no targets."""
    return sum(scores.values()) / len(scores) if scores else 0.0
