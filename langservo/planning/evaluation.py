"""Scoring a planner against the task table (the paper's "correctness of constraints").

A plan is correct for a row when its context, its grasp constraint kinds and its place constraint
kinds (as sets) equal the row's. Prompts are reported but not scored: the paper scores the
constraint choice. Two sets of instructions are scored: the table's own task texts (46) and the
reworded instructions in `reworded.csv` (id, text; several per task id). Results are laid out per
row of the paper's table beside the paper's GPT-4o accuracy (`paper_row_acc`).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Any, Protocol

from langservo.planning.plan import Plan
from langservo.tasktable import TaskRow, get_task, load_tasks


class Planner(Protocol):
    name: str

    def plan(self, text: str, image: Any = None) -> Plan: ...


@dataclass(frozen=True)
class Reworded:
    """A reworded instruction for one task id."""

    id: str
    text: str


@dataclass(frozen=True)
class PlanScore:
    """One instruction's outcome. predicted is None when the planner raised (error says why)."""

    id: str
    table_row: int
    text: str
    correct: bool
    prompts_match: bool
    expected: dict[str, Any]
    predicted: dict[str, Any] | None
    error: str = ""


@dataclass(frozen=True)
class RowScore:
    """Accuracy for one row of the paper's table."""

    table_row: int
    context: str
    paper_constraints: str
    targets: int
    correct: int
    accuracy: float
    paper_row_acc: float  # the paper's GPT-4o accuracy for this row
    reworded_n: int
    reworded_correct: int
    reworded_accuracy: float | None


@dataclass(frozen=True)
class PlanEvalReport:
    planner: str
    accuracy: float  # over the table's task texts
    reworded_accuracy: float | None
    prompt_accuracy: float  # task texts whose prompts equal the table's exactly (not scored by the paper)
    paper_accuracy: float  # the paper's GPT-4o accuracy averaged over the same targets
    rows: list[RowScore]
    tasks: list[PlanScore]
    reworded: list[PlanScore]

    def to_dict(self) -> dict[str, Any]:
        return {
            "planner": self.planner,
            "accuracy": self.accuracy,
            "reworded_accuracy": self.reworded_accuracy,
            "prompt_accuracy": self.prompt_accuracy,
            "paper_accuracy": self.paper_accuracy,
            "n_tasks": len(self.tasks),
            "n_reworded": len(self.reworded),
            "rows": [asdict(r) for r in self.rows],
            "tasks": [asdict(t) for t in self.tasks],
            "reworded": [asdict(t) for t in self.reworded],
        }

    def to_markdown(self) -> str:
        lines = [
            f"Planner `{self.planner}`: constraint accuracy {self.accuracy:.1%} on {len(self.tasks)} task texts"
            + (f", {self.reworded_accuracy:.1%} on {len(self.reworded)} reworded instructions" if self.reworded else "")
            + f" (paper GPT-4o: {self.paper_accuracy:.1%})",
            "",
            "| Row | Context | Constraints (paper) | Targets | Accuracy | GPT-4o (paper) | Reworded |",
            "|---:|---|---|---:|---:|---:|---:|",
        ]
        for r in self.rows:
            rew = f"{r.reworded_accuracy:.3f} ({r.reworded_correct}/{r.reworded_n})" if r.reworded_n else "-"
            lines.append(
                f"| {r.table_row} | {r.context} | {r.paper_constraints} | {r.targets} | "
                f"{r.accuracy:.3f} | {r.paper_row_acc:.3f} | {rew} |"
            )
        failures = [s for s in (*self.tasks, *self.reworded) if not s.correct]
        if failures:
            lines += ["", "Incorrect:"]
            for s in failures:
                got = s.error or _describe(s.predicted)
                lines.append(f"- {s.id} {s.text!r}: expected {_describe(s.expected)}, got {got}")
        return "\n".join(lines)


def _describe(plan: dict[str, Any] | None) -> str:
    if plan is None:
        return "nothing"
    kinds = lambda key: " ".join(sorted(c["kind"] for c in plan[key])) or "-"  # noqa: E731
    return f"{plan['context']} [{kinds('grasp_constraints')}; {kinds('place_constraints')}]"


def load_reworded() -> tuple[Reworded, ...]:
    """The bundled reworded instructions (`langservo/planning/reworded.csv`)."""
    text = resources.files(__package__).joinpath("reworded.csv").read_text(encoding="utf-8")
    return tuple(Reworded(id=r["id"], text=r["text"]) for r in csv.DictReader(text.splitlines()))


def plan_matches(plan: Plan, row: TaskRow) -> bool:
    """The paper's criterion: same context and the same constraint kinds per stage."""
    return (
        plan.context == row.context
        and plan.grasp_kinds == frozenset(row.grasp_constraints)
        and plan.place_kinds == frozenset(row.place_constraints)
    )


def score_instruction(
    planner: Planner, row: TaskRow, text: str, image_for: Callable[[TaskRow], Any] | None = None
) -> PlanScore:
    """Plan one instruction for `row` and score it; planner errors count as incorrect."""
    expected = Plan.from_task_row(row)
    try:
        plan = planner.plan(text, image_for(row) if image_for else None)
    except (ValueError, KeyError, RuntimeError) as exc:  # parse, validation and endpoint errors
        return PlanScore(row.id, row.table_row, text, False, False, expected.to_dict(), None, str(exc).splitlines()[0])
    prompts_match = plan.prompts == expected.prompts
    return PlanScore(row.id, row.table_row, text, plan_matches(plan, row), prompts_match, expected.to_dict(),
                     plan.to_dict())


def plan_eval(
    planner: Planner,
    tasks: Sequence[TaskRow] | None = None,
    reworded: Sequence[Reworded] | None = None,
    image_for: Callable[[TaskRow], Any] | None = None,
) -> PlanEvalReport:
    """Score `planner` on the table's task texts and the reworded instructions.

    tasks: rows to score (default: all 46); reworded: instructions (default: the bundled file,
    limited to the ids in `tasks`); image_for: the first image for a row (None: text only).
    """
    tasks = list(load_tasks() if tasks is None else tasks)
    if not tasks:
        raise ValueError("no tasks to evaluate")
    ids = {r.id for r in tasks}
    reworded = [r for r in (load_reworded() if reworded is None else reworded) if r.id in ids]
    task_scores = [score_instruction(planner, row, row.task_text, image_for) for row in tasks]
    rew_scores = [score_instruction(planner, get_task(r.id), r.text, image_for) for r in reworded]

    rows: list[RowScore] = []
    for table_row in sorted({r.table_row for r in tasks}):
        members = [r for r in tasks if r.table_row == table_row]
        t_scores = [s for s in task_scores if s.table_row == table_row]
        r_scores = [s for s in rew_scores if s.table_row == table_row]
        correct = sum(s.correct for s in t_scores)
        r_correct = sum(s.correct for s in r_scores)
        rows.append(
            RowScore(
                table_row=table_row,
                context=members[0].context,
                paper_constraints=members[0].paper_row_constraints,
                targets=len(members),
                correct=correct,
                accuracy=correct / len(members),
                paper_row_acc=members[0].paper_row_acc,
                reworded_n=len(r_scores),
                reworded_correct=r_correct,
                reworded_accuracy=r_correct / len(r_scores) if r_scores else None,
            )
        )
    return PlanEvalReport(
        planner=getattr(planner, "name", type(planner).__name__),
        accuracy=sum(s.correct for s in task_scores) / len(task_scores),
        reworded_accuracy=sum(s.correct for s in rew_scores) / len(rew_scores) if rew_scores else None,
        prompt_accuracy=sum(s.prompts_match for s in task_scores) / len(task_scores),
        paper_accuracy=sum(r.paper_row_acc for r in tasks) / len(tasks),
        rows=rows,
        tasks=task_scores,
        reworded=rew_scores,
    )
