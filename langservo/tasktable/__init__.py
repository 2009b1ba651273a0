"""The paper's 46 manipulation targets (its robot-control table), as data.

`paper_tasks.csv` is the suite's specification: the simulator builds a scene per row, the
planner is scored against its constraint columns, and the suite runner lays its results out by
`table_row`. See `README.md` beside it for the columns. The names load on first access (see
`langservo.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {"CONTEXTS": "table", "TaskRow": "table", "get_task": "table", "load_tasks": "table"}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .table import CONTEXTS, TaskRow, get_task, load_tasks

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
