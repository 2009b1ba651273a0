"""The rows of `paper_tasks.csv` as `TaskRow`s, loaded once."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import cache
from importlib import resources

from langservo.geometry.spec import ConstraintSpec

CONTEXTS: tuple[str, ...] = ("reach-and-grasp", "pick-and-place", "pull-open", "grasp-and-pour")


@dataclass(frozen=True)
class TaskRow:
    """One target of the paper's robot-control table."""

    id: str
    context: str
    table_row: int
    target: str
    task_text: str
    prompt_carried: str  # "" for object-gripper interaction
    prompt_target: str
    grasp_constraints: tuple[str, ...]
    place_constraints: tuple[str, ...]
    paper_row_constraints: str
    paper_row_acc: float
    paper_row_success_clipu2net: float
    paper_row_success_classical: float

    @property
    def interaction(self) -> str:
        """"object-object" when something is carried to the target, else "object-gripper"."""
        return "object-object" if self.prompt_carried else "object-gripper"

    def grasp_specs(self) -> list[ConstraintSpec]:
        """Grasp-stage constraints: the gripper (heuristic features) against the object to grasp."""
        return [ConstraintSpec.parse(k, source="gripper") for k in self.grasp_constraints]

    def place_specs(self) -> list[ConstraintSpec]:
        """Place-stage constraints: the carried object against the target container."""
        return [ConstraintSpec.parse(k, source="carried") for k in self.place_constraints]


def _row(raw: dict[str, str]) -> TaskRow:
    return TaskRow(
        id=raw["id"],
        context=raw["context"],
        table_row=int(raw["table_row"]),
        target=raw["target"],
        task_text=raw["task_text"],
        prompt_carried=raw["prompt_carried"].strip(),
        prompt_target=raw["prompt_target"].strip(),
        grasp_constraints=tuple(raw["grasp_constraints"].split()),
        place_constraints=tuple(raw["place_constraints"].split()),
        paper_row_constraints=raw["paper_row_constraints"],
        paper_row_acc=float(raw["paper_row_acc"]),
        paper_row_success_clipu2net=float(raw["paper_row_success_clipu2net"]),
        paper_row_success_classical=float(raw["paper_row_success_classical"]),
    )


@cache
def load_tasks() -> tuple[TaskRow, ...]:
    """All 46 rows of the bundled task table, in table order."""
    text = resources.files(__package__).joinpath("paper_tasks.csv").read_text(encoding="utf-8")
    return tuple(_row(raw) for raw in csv.DictReader(text.splitlines()))


def get_task(task_id: str) -> TaskRow:
    """The row with this id; a clear error listing valid ids otherwise."""
    for row in load_tasks():
        if row.id == task_id:
            return row
    ids = ", ".join(r.id for r in load_tasks())
    raise KeyError(f"unknown task id {task_id!r}; valid ids: {ids}")
