"""The suite over several start seeds: one run folder per seed, one table of their means and spread.

A single seed draws one start pose per (target, attempt); the spread between seeds is larger than
most single changes, so the headline is the mean over seeds with its range beside it. Each seed's
run is an ordinary suite folder (`OUT/seed-<S>/`, resumable, with its own table); `OUT/suite.*`
holds the table over seeds.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from langservo.pipeline.report import MODE_TITLES, _pct, bar_chart, summarize, table_rows
from langservo.pipeline.results import AttemptLog, write_json_atomic
from langservo.tasktable import TaskRow, load_tasks

SEED_DIR_PREFIX = "seed-"
MAX_SEEDS = 100


def parse_seeds(text: str) -> tuple[int, ...]:
    """'0-4', '0,2,5' or '0-2,7' -> the sorted distinct seeds; ValueError that says the form."""
    seeds: set[int] = set()
    for part in (p.strip() for p in str(text).split(",")):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ValueError(f"--seeds {text!r}: use a list and/or ranges of non-negative integers, e.g. 0-4 or 0,2,5")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise ValueError(f"--seeds {text!r}: range {part} runs backwards")
        seeds.update(range(lo, hi + 1))
        if len(seeds) > MAX_SEEDS:
            raise ValueError(f"--seeds {text!r}: more than {MAX_SEEDS} seeds")
    return tuple(sorted(seeds))


def seed_dir(out_dir: Path, seed: int) -> Path:
    return Path(out_dir) / f"{SEED_DIR_PREFIX}{seed}"


def seed_dirs(run_dir: Path) -> dict[int, Path]:
    """The per-seed folders of a multi-seed run, by seed ({} for a single-seed run folder)."""
    found: dict[int, Path] = {}
    for p in Path(run_dir).glob(f"{SEED_DIR_PREFIX}*"):
        tail = p.name[len(SEED_DIR_PREFIX):]
        if p.is_dir() and tail.isdigit():
            found[int(tail)] = p
    return dict(sorted(found.items()))


def _spread(values: Sequence[float]) -> dict[str, Any]:
    """Mean, min, max and the half-width of a 95% Student-t interval over seeds (None for one seed)."""
    n = len(values)
    mean = sum(values) / n
    half = None
    if n > 1:
        from scipy.stats import t

        sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
        half = float(t.ppf(0.975, n - 1) * sd / math.sqrt(n))
    return {"mean": mean, "min": min(values), "max": max(values), "ci95": half}


def seeds_summary(per_seed: Mapping[int, Mapping[str, Any]],
                  require_all: bool = True) -> dict[str, Any]:
    """The table over seeds from each seed's `report.summarize` output. A mode must have run the same
    targets on each of its seeds, so that its means compare like with like; with `require_all` it
    must have run on every seed, else each mode's column is over the seeds it ran (named per mode)."""
    if not per_seed:
        raise ValueError("no seed has any attempts")
    seeds = sorted(per_seed)
    modes = list(dict.fromkeys(m for s in seeds for m in per_seed[s]["modes"]))
    out: dict[str, Any] = {"seeds": seeds, "modes": {}, "per_seed_meta": {}}
    for s in seeds:
        out["per_seed_meta"][str(s)] = per_seed[s].get("meta", {})
    for mode in modes:
        missing = [s for s in seeds if mode not in per_seed[s]["modes"]]
        if missing and require_all:
            raise ValueError(f"perception {mode!r} has no attempts for seed(s) {missing}: run them first")
        ran = [s for s in seeds if s not in missing]
        data = [per_seed[s]["modes"][mode] for s in ran]
        targets = [sorted(d["tasks"]) for d in data]
        if any(t != targets[0] for t in targets):
            raise ValueError(f"perception {mode!r} ran other targets on different seeds: rerun with the same --tasks")
        rows = sorted({r for d in data for r in d["row_success"]}, key=int)
        out["modes"][mode] = {
            "seeds": ran,
            "average_success": _spread([d["average_success"] for d in data]),
            "per_seed": {str(s): d["average_success"] for s, d in zip(ran, data)},
            "targets_run": len(targets[0]),
            "row_success": {r: _spread([d["row_success"][r] for d in data]) for r in rows},
            "tasks": {tid: _spread([d["tasks"][tid]["score"] for d in data]) for tid in targets[0]},
        }
    return out


def _cell(spread: Mapping[str, Any] | None) -> str:
    if spread is None:
        return "-"
    if spread["min"] == spread["max"]:
        return _pct(spread["mean"])
    return f"{_pct(spread['mean'])} ({_pct(spread['min'])}-{_pct(spread['max'])})"


def _mode_seeds(summary: Mapping[str, Any], mode: str) -> list[int]:
    return list(summary["modes"][mode].get("seeds", summary["seeds"]))


def _mode_head(summary: Mapping[str, Any], mode: str, name_seeds: bool) -> str:
    """A column's title, naming its seeds when the columns ran on different ones."""
    title = MODE_TITLES.get(mode, mode)
    return f"{title}, seeds {', '.join(map(str, _mode_seeds(summary, mode)))}" if name_seeds else title


def markdown_seeds_table(summary: Mapping[str, Any], rows: Sequence[TaskRow] | None = None) -> str:
    """The paper's table layout; each of our cells is the mean over seeds (min-max over seeds)."""
    rows = list(rows or load_tasks())
    modes = list(summary["modes"])
    seeds = ", ".join(str(s) for s in summary["seeds"])
    same = all(_mode_seeds(summary, m) == list(summary["seeds"]) for m in modes)
    head = ["Context", "Targets", "Constraint(s)"] + [_mode_head(summary, m, not same) for m in modes]
    head += ["Paper CLIPU2Net", "Paper classical"]
    over = f"seeds {seeds}" if same else "the seeds named in each column's title"
    lines = [f"Mean over {over} (min-max over seeds in brackets).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row_no, first, cells in table_rows(rows):
        cells += [_cell(summary["modes"][m]["row_success"].get(str(row_no))) for m in modes]
        cells += [_pct(first.paper_row_success_clipu2net), _pct(first.paper_row_success_classical)]
        lines.append("| " + " | ".join(cells) + " |")
    avg = ["**Average over targets**", "", ""]
    for m in modes:
        a = summary["modes"][m]["average_success"]
        ci = "" if a["ci95"] is None else f" ± {100 * a['ci95']:.1f}"
        span = "" if a["min"] == a["max"] else f" ({_pct(a['min'])}-{_pct(a['max'])})"
        avg.append(f"**{100 * a['mean']:.1f}%**{ci}{span}")
    avg += [_pct(sum(r.paper_row_success_clipu2net for r in rows) / len(rows)),
            _pct(sum(r.paper_row_success_classical for r in rows) / len(rows))]
    lines.append("| " + " | ".join(avg) + " |")
    per_seed = [f"{MODE_TITLES.get(m, m)}: " + ", ".join(f"seed {s} {100 * v:.1f}%" for s, v in d["per_seed"].items())
                for m, d in summary["modes"].items()]
    lines += ["", "Per seed: " + "; ".join(per_seed) + ". ± is the half-width of a 95% t-interval over seeds."]
    return "\n".join(lines) + "\n"


def write_seeds_report(run_dirs: Mapping[int, Sequence[Path]], out_dir: Path,
                       planner_row_acc: Mapping[int, float] | None = None,
                       meta: Mapping[str, Any] | None = None, require_all: bool = True) -> dict[str, Path]:
    """`out_dir/suite.{md,json,png}` over seeds from each seed's run folder(s) (one per mode)."""
    per_seed: dict[int, dict[str, Any]] = {}
    for seed, dirs in run_dirs.items():
        logs = [AttemptLog.for_folder(d) for d in dirs]
        seen: dict[str, Path] = {}
        for d, one in zip(dirs, logs):
            for mode in one.perceptions():
                if mode in seen:
                    raise ValueError(f"perception {mode!r} is in both {seen[mode]} and {d}; merge one run per mode")
                seen[mode] = Path(d)
        log = AttemptLog.for_folder(dirs[0])
        log.records = [r for one in logs for r in one.records]
        if log.records:
            per_seed[seed] = summarize(log, planner_row_acc=planner_row_acc)
    summary = seeds_summary(per_seed, require_all=require_all)
    summary["meta"] = dict(meta or {})
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "suite.md"
    tmp = md.with_suffix(".md.tmp")
    tmp.write_text(markdown_seeds_table(summary), encoding="utf-8")
    tmp.replace(md)
    write_json_atomic(out_dir / "suite.json", summary)
    means = {"modes": {m: {"row_success": {r: s["mean"] for r, s in d["row_success"].items()}}
                       for m, d in summary["modes"].items()}}
    spread = {m: {r: (s["min"], s["max"]) for r, s in d["row_success"].items()} for m, d in summary["modes"].items()}
    same = all(d["seeds"] == summary["seeds"] for d in summary["modes"].values())
    over = f"seeds {', '.join(map(str, summary['seeds']))}" if same else "each mode's seeds (suite.md names them)"
    png = bar_chart(means, out_dir / "suite.png", spread=spread,
                    title=f"Robot control success per row, mean over {over}")
    return {"markdown": md, "json": out_dir / "suite.json", "chart": png}


def merge_seed_runs(run_dirs: Sequence[Path], out_dir: Path,
                    planner_row_acc: Mapping[int, float] | None = None) -> dict[str, Path]:
    """One table over seeds from several multi-seed runs (one per perception mode), each holding
    `seed-<S>/` folders; a run with fewer seeds gives a column over its own seeds, named in its title."""
    runs = [(Path(d), seed_dirs(Path(d))) for d in run_dirs]
    for d, found in runs:
        if not found:
            raise ValueError(f"{d} has no {SEED_DIR_PREFIX}<S> folders; merge single-seed runs without them")
    seeds = sorted({s for _, found in runs for s in found})
    per_seed = {s: [found[s] for _, found in runs if s in found] for s in seeds}
    return write_seeds_report(per_seed, out_dir, planner_row_acc=planner_row_acc,
                              meta={"runs": [str(d) for d, _ in runs]}, require_all=False)
