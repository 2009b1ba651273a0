"""The paper's robot-control table from suite attempts: markdown, JSON and a bar chart."""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from langservo.pipeline.results import AttemptLog, write_json_atomic
from langservo.pipeline.scoring import average, row_rates, target_score
from langservo.tasktable import TaskRow, load_tasks

# Order and names of perception modes in the table.
MODE_TITLES: dict[str, str] = {"model": "CLIPU2Net (ours)", "oracle": "Oracle masks", "classical": "Classical (KLT)"}


def mode_scores(log: AttemptLog, mode: str, rows: Sequence[TaskRow]) -> dict[str, float]:
    """Paper score per target for one perception mode (targets with no attempts are left out)."""
    return {r.id: target_score(log.successes(r.id, mode)) for r in rows if log.attempts(r.id, mode)}


def summarize(
    log: AttemptLog,
    rows: Sequence[TaskRow] | None = None,
    planner_row_acc: Mapping[int, float] | None = None,
    meta: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Everything the table shows, as JSON-ready data."""
    rows = list(rows or load_tasks())
    modes = [m for m in MODE_TITLES if m in log.perceptions()] + [
        m for m in log.perceptions() if m not in MODE_TITLES
    ]
    out: dict[str, Any] = {"meta": dict(meta or {}), "modes": {}}
    for mode in modes:
        scores = mode_scores(log, mode, rows)
        out["modes"][mode] = {
            "average_success": average(scores),
            "targets_run": len(scores),
            "row_success": {str(k): v for k, v in row_rates(rows, scores).items()},
            "tasks": {tid: {"score": s, "attempts": log.attempts(tid, mode)} for tid, s in scores.items()},
        }
    if planner_row_acc is not None:
        out["planner_row_accuracy"] = {str(k): v for k, v in planner_row_acc.items()}
    return out


def _row_groups(rows: Sequence[TaskRow]) -> dict[int, list[TaskRow]]:
    groups: dict[int, list[TaskRow]] = {}
    for r in rows:
        groups.setdefault(r.table_row, []).append(r)
    return groups


def table_rows(rows: Sequence[TaskRow]) -> Iterator[tuple[int, TaskRow, list[str]]]:
    """Per row of the paper's table: its number, its first target and the leading cells (context,
    shown once per run of rows with the same context; targets; constraints)."""
    last_context = None
    for row_no, group in _row_groups(rows).items():
        first = group[0]
        context = first.context if first.context != last_context else ""
        last_context = first.context
        yield row_no, first, [context, ", ".join(r.target for r in group), first.paper_row_constraints]


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def markdown_table(summary: Mapping[str, Any], rows: Sequence[TaskRow] | None = None) -> str:
    """Laid out like the paper's "Results for robot control" table, our modes beside the paper's."""
    rows = list(rows or load_tasks())
    modes = list(summary["modes"])
    planner = summary.get("planner_row_accuracy")
    head = ["Context", "Targets", "Constraint(s)"]
    head += ["Acc (rules)"] if planner is not None else []
    head += ["Acc (paper GPT-4o)"] + [MODE_TITLES.get(m, m) for m in modes]
    head += ["Paper CLIPU2Net", "Paper classical"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row_no, first, cells in table_rows(rows):
        if planner is not None:
            cells.append(_pct(planner.get(str(row_no))))
        cells.append(_pct(first.paper_row_acc))
        for m in modes:
            cells.append(_pct(summary["modes"][m]["row_success"].get(str(row_no))))
        cells += [_pct(first.paper_row_success_clipu2net), _pct(first.paper_row_success_classical)]
        lines.append("| " + " | ".join(cells) + " |")
    paper_avg_model = sum(r.paper_row_success_clipu2net for r in rows) / len(rows)
    paper_avg_classical = sum(r.paper_row_success_classical for r in rows) / len(rows)
    avg = ["**Average over targets**", "", ""] + ([""] if planner is not None else []) + [""]
    avg += [
        f"{_pct(summary['modes'][m]['average_success'])} ({summary['modes'][m]['targets_run']} targets)"
        for m in modes
    ]
    avg += [_pct(paper_avg_model), _pct(paper_avg_classical)]
    lines.append("| " + " | ".join(avg) + " |")
    return "\n".join(lines) + "\n"


def bar_chart(summary: Mapping[str, Any], path: Path, rows: Sequence[TaskRow] | None = None,
              spread: Mapping[str, Mapping[str, tuple[float, float]]] | None = None,
              title: str = "Robot control success per row of the paper's table") -> Path:
    """Grouped bars of success per table row: each of our modes and the paper's two columns.
    `spread`: per mode and row, a (low, high) range drawn as an error bar (e.g. min-max over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = list(rows or load_tasks())
    groups = _row_groups(rows)
    row_ids = list(groups)
    series: list[tuple[str, list[float], Any]] = []
    for m, data in summary["modes"].items():
        values = [data["row_success"].get(str(r), np.nan) for r in row_ids]
        yerr = None
        if spread is not None and m in spread:
            lo_hi = [spread[m].get(str(r), (v, v)) for r, v in zip(row_ids, values)]
            yerr = np.array([[v - lo for (lo, _), v in zip(lo_hi, values)],
                             [hi - v for (_, hi), v in zip(lo_hi, values)]])
        series.append((MODE_TITLES.get(m, m), values, yerr))
    series.append(("Paper CLIPU2Net", [groups[r][0].paper_row_success_clipu2net for r in row_ids], None))
    series.append(("Paper classical", [groups[r][0].paper_row_success_classical for r in row_ids], None))
    fig, ax = plt.subplots(figsize=(11, 4))
    width = 0.8 / len(series)
    x = np.arange(len(row_ids))
    for i, (label, values, yerr) in enumerate(series):
        ax.bar(x + (i - (len(series) - 1) / 2) * width, values, width, label=label, yerr=yerr, capsize=2)
    ax.set_xticks(x, [f"row {r}\n{groups[r][0].context}" for r in row_ids], fontsize=7)
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8, ncol=len(series))
    ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(
    log: AttemptLog,
    out_dir: Path,
    planner_row_acc: Mapping[int, float] | None = None,
    meta: Mapping[str, Any] | None = None,
    stem: str = "suite",
) -> dict[str, Path]:
    """Write `<stem>.md`, `<stem>.json` and `<stem>.png` into `out_dir`; returns their paths."""
    out_dir = Path(out_dir)
    summary = summarize(log, planner_row_acc=planner_row_acc, meta=meta)
    md = out_dir / f"{stem}.md"
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = md.with_suffix(".md.tmp")
    tmp.write_text(markdown_table(summary), encoding="utf-8")
    tmp.replace(md)
    write_json_atomic(out_dir / f"{stem}.json", summary)
    png = bar_chart(summary, out_dir / f"{stem}.png")
    return {"markdown": md, "json": out_dir / f"{stem}.json", "chart": png}
