"""The suite runner: the paper's 46 targets, three attempts each, scored like the paper.

    from langservo.pipeline.suite_runner import SuiteConfig, run_suite
    summary = run_suite(SuiteConfig(perceptions=("oracle",), out_dir=Path("out")))

Each finished attempt is appended (one fsynced line) to `out_dir/results.jsonl` (`AttemptLog`), so
an interrupted run resumes where it stopped: a target gets attempts until its first success or three
failures (`scoring.attempts_needed`). Attempt k of a target always starts from the same scene
(seed derived from the run seed, the task and k), so reruns are comparable. After every target
the table is rewritten (`report.write_report`: `suite.md`, `suite.json`, `suite.png`). One process
at a time runs in a folder, and a resume must use the settings recorded in its `run.json`
(`runfolder.RunFolder`).
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from langservo.hardware import cpu_name
from langservo.pipeline.environment import SimTaskEnvironment, environment_facts, make_sim_world
from langservo.pipeline.perception_setup import PERCEPTION_MODES, PerceptionFactory, PerceptionSetupError
from langservo.pipeline.report import write_report
from langservo.pipeline.results import LOG_NAME, AttemptLog, write_log
from langservo.pipeline.runfolder import DEFAULT_SUITE_OUT, RunFolder, RunSettings
from langservo.pipeline.runner import TaskResult, TaskRunConfig, run_task
from langservo.pipeline.scoring import attempts_needed
from langservo.pixels import REFERENCE_WIDTH
from langservo.tasktable import TaskRow, get_task, load_tasks

PLANNERS: tuple[str, ...] = ("rules", "table", "llm")


@dataclass(frozen=True)
class SuiteConfig:
    """What to run. `planner`: "rules" (the offline rule planner from the task text, the default),
    "table" (the task table's ground-truth constraints) or "llm" (an OpenAI-compatible model)."""

    perceptions: tuple[str, ...] = ("oracle",)
    tasks: tuple[str, ...] = ()  # ids; empty = all 46
    attempts: int = 3
    seed: int = 0
    out_dir: Path = DEFAULT_SUITE_OUT
    video: bool = False
    image_size: int = REFERENCE_WIDTH
    model_dir: str | None = None
    dtype: str = "fp32"
    planner: str = "rules"
    threads: int | None = None  # torch CPU threads for model perception (None: half the cores)
    perception_latency: float | None = None  # segmenter latency in simulated s (`PerceptionFactory.latency`)
    background: bool = False  # segmenter in the background, tracking in between (`PerceptionFactory.background`)
    allow_code_change: bool = False  # resume a folder whose attempts ran under other code
    run: TaskRunConfig = field(default_factory=TaskRunConfig)

    def __post_init__(self) -> None:
        bad = [p for p in self.perceptions if p not in PERCEPTION_MODES]
        if bad or not self.perceptions:
            raise ValueError(f"perception modes must be among {', '.join(PERCEPTION_MODES)}, "
                             f"got {list(self.perceptions)}")
        if not 1 <= self.attempts <= 3:
            raise ValueError(f"attempts must be 1..3 (the paper's scoring counts three), got {self.attempts}")
        if self.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {', '.join(PLANNERS)}, got {self.planner!r}")
        for tid in self.tasks:
            get_task(tid)  # a clear error listing the valid ids
        for mode in self.perceptions:  # latency and background settings, checked before anything runs
            try:
                self.factory(mode)
            except PerceptionSetupError as exc:
                raise ValueError(str(exc)) from exc

    def factory(self, mode: str) -> PerceptionFactory:
        """The perception factory of `mode` with this run's model, precision, threads and latency."""
        return PerceptionFactory(mode, self.model_dir, self.dtype, threads=self.threads,
                                 latency=self.perception_latency, background=self.background)

    def rows(self) -> list[TaskRow]:
        return [get_task(t) for t in self.tasks] if self.tasks else list(load_tasks())


def attempt_seed(seed: int, task_id: str, attempt: int) -> int:
    """Deterministic scene seed of one attempt (independent of which other tasks are run)."""
    return (seed * 1_000_003 + zlib.crc32(task_id.encode()) * 7 + attempt) % (2**32)


def attempt_record(row: TaskRow, mode: str, attempt: int, seed: int, result: TaskResult,
                   facts: dict[str, Any], planner: str, video: str | None) -> dict[str, Any]:
    """The JSON record of one attempt (one line of `results.jsonl`)."""
    from langservo.planning import plan_matches

    plan_ok = None if result.plan is None else bool(plan_matches(result.plan, row))
    return {
        "task": row.id,
        "perception": mode,
        "attempt": attempt,
        "success": bool(result.success),
        "reason": result.reason,
        "failed_stage": result.failed_stage,
        "seed": seed,
        "planner": planner,
        "plan_matches_table": plan_ok,
        "plan": None if result.plan is None else result.plan.to_dict(),
        "start": facts,
        "iterations": {s.name: s.iterations for s in result.stages},
        "final_errors": {s.name: (None if s.servo is None or s.servo.final_error is None
                                  else [round(float(x), 4) for x in s.servo.final_error]) for s in result.stages},
        "stages": [s.to_dict() for s in result.stages],
        "duration_s": round(result.duration_s, 2),
        "video": video,
        "traceback": result.traceback,
    }


def _planner_for(name: str, row: TaskRow) -> Any:
    from langservo.planning import Plan, make_planner

    if name == "table":
        return Plan.from_task_row(row)
    return make_planner(name)


def planner_row_accuracy() -> dict[int, float]:
    """The rule planner's constraint accuracy per paper table row (planning.plan_eval)."""
    from langservo.planning import RulePlanner, plan_eval

    report = plan_eval(RulePlanner())
    out: dict[int, float] = {}
    for rs in getattr(report, "rows", []):
        out[int(rs.table_row)] = float(rs.accuracy)
    return out


def run_suite(config: SuiteConfig, log: Callable[[str], None] = print,
              world: Any = None) -> dict[str, Any]:
    """Run every missing attempt of `config`, appending to `out_dir/results.jsonl`; returns the
    report paths and per-mode averages. Attempts that fail are recorded, never raised. Raises
    `RunFolderError` when another process runs in `out_dir`, its log is damaged or its attempts ran
    under other settings."""
    with RunFolder(config.out_dir) as folder:
        attempts_log = AttemptLog.for_folder(config.out_dir)
        meta = _meta(config)  # the commit that runs now (the tree may move on during a long run)
        _check_settings(folder, config, attempts_log, meta)
        return _run_attempts(config, attempts_log, meta, log, world)


def _check_settings(folder: RunFolder, config: SuiteConfig, log: AttemptLog, meta: dict[str, Any]) -> None:
    """Record `config`'s settings in the folder, or refuse when its attempts ran under other ones."""
    folder.check_settings(RunSettings.of(config), bool(log.records), info={"started_at_commit": meta["commit"]},
                          allow_code_change=config.allow_code_change)


def _run_attempts(config: SuiteConfig, attempts_log: AttemptLog, meta: dict[str, Any],
                  log: Callable[[str], None], world: Any) -> dict[str, Any]:
    from langservo.pipeline.videofile import VideoRecorder
    from langservo.pipeline.overlay import overlay_frame

    out = Path(config.out_dir)
    factories = {m: config.factory(m).prepare() for m in config.perceptions}
    # Without a caller's world, every attempt gets a new simulator: pybullet's state carries history
    # (body ids, contact caches), and an attempt's outcome must not depend on the rows run before it.
    own_world = world is None
    world = world or make_sim_world(config.image_size, config.seed)
    used = False  # has the world run an attempt yet?
    try:
        acc = planner_row_accuracy()
        for row in config.rows():
            for mode in config.perceptions:
                done = attempts_log.successes(row.id, mode)
                todo = attempts_needed(done, config.attempts)
                for attempt in range(len(done) + 1, len(done) + todo + 1):  # 1-based, as the paper counts
                    seed = attempt_seed(config.seed, row.id, attempt)
                    if own_world and used:
                        world.close()
                        world = make_sim_world(config.image_size, config.seed)
                    used = True
                    env = SimTaskEnvironment.reset(world, row.id, seed)
                    facts = environment_facts(env)
                    recorder = None
                    on_step = None
                    if config.video:
                        recorder = VideoRecorder(out / "videos" / mode / f"{row.id}_{attempt}.mp4")
                        on_step = lambda ev, rec=recorder: rec.add(overlay_frame(ev))  # noqa: E731
                    plan_or_text = _planner_for(config.planner, row)
                    task: Any = plan_or_text if config.planner == "table" else row.task_text
                    planner = None if config.planner == "table" else plan_or_text
                    t0 = time.perf_counter()
                    result = run_task(task, env, factories[mode].for_env(env), planner=planner,
                                      config=config.run, on_step=on_step)
                    video = None
                    if recorder is not None:
                        written = recorder.write()
                        video = None if written is None else str(written)
                    record = attempt_record(row, mode, attempt, seed, result, facts, config.planner, video)
                    record["commit"] = meta["commit"]
                    attempts_log.append(record)
                    log(f"{row.id:5s} {mode:9s} attempt {attempt}: {'success' if result.success else 'FAIL'} "
                        f"- {result.reason} ({time.perf_counter() - t0:.1f} s, "
                        f"{', '.join(f'{s.name} {s.iterations} it' for s in result.stages)})")
                    if result.success:
                        break
            write_report(attempts_log, out, planner_row_acc=acc, meta=_run_meta(attempts_log, meta))
        paths = write_report(attempts_log, out, planner_row_acc=acc, meta=_run_meta(attempts_log, meta))
    finally:
        if own_world:
            world.close()
    return _summary(attempts_log, acc, meta, paths)


def _summary(log: AttemptLog, acc: Mapping[int, float], meta: dict[str, Any],
             paths: Mapping[str, Path]) -> dict[str, Any]:
    """What `run_suite` returns: the table's paths and, per mode, the average success and targets run."""
    from langservo.pipeline.report import summarize

    summary = summarize(log, planner_row_acc=acc, meta=meta)
    return {"paths": {k: str(v) for k, v in paths.items()},
            "average_success": {m: d["average_success"] for m, d in summary["modes"].items()},
            "targets_run": {m: d["targets_run"] for m, d in summary["modes"].items()}}


def worker_shares(config: SuiteConfig, workers: int) -> list[SuiteConfig]:
    """`config` split into at most `workers` interleaved shares of its targets (neighbouring rows of the
    table cost alike, so interleaving balances the load), each resumable in OUT/workers/<k>-of-<n>/."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    ids = [r.id for r in config.rows()]
    shares = [tuple(ids[k::workers]) for k in range(workers) if ids[k::workers]]
    out = Path(config.out_dir) / "workers"
    return [dataclasses.replace(config, tasks=share, out_dir=out / f"{k + 1}-of-{len(shares)}")
            for k, share in enumerate(shares)]


def _run_share(config: SuiteConfig, parent_pid: int) -> None:
    from langservo.pipeline.lifetime import worker_init

    worker_init(parent_pid)
    run_suite(config, log=lambda line: print(line, flush=True))


def _run_shares(shares: Sequence[SuiteConfig]) -> None:
    """Each share in its own process. Plain processes, not a Pool: a Pool worker that finished its share
    waits for the next task holding the task queue's lock, and Pool.terminate on Ctrl-C then blocks on
    that lock. Leaving (Ctrl-C, SIGTERM, a failed share) stops them all."""
    import multiprocessing as mp
    import os

    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_run_share, args=(share, os.getpid())) for share in shares]
    try:
        for p in procs:
            p.start()
        for p in procs:
            p.join()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(5)
    failed = [(share.out_dir.name, p.exitcode) for share, p in zip(shares, procs) if p.exitcode != 0]
    if failed:
        raise RuntimeError(f"suite workers failed (share, exit code): {failed}; rerun the same command to resume")


def run_suite_parallel(config: SuiteConfig, workers: int) -> dict[str, Any]:
    """`run_suite` in `workers` processes, each with its own simulator (and model), over interleaved
    shares of the targets; their attempts are merged into OUT/results.jsonl and OUT's table.

    Resumable like `run_suite` when rerun with the same `workers` (each share keeps its own log in
    OUT/workers/). Rows whose attempts OUT/results.jsonl already holds in full (a serial run's, an earlier
    merge's) are not run again, and the merge keeps them. Results do not depend on the number of workers:
    every attempt's scene comes from (seed, task, attempt) alone. Give model perception `threads` so that
    workers x threads <= cores.
    """
    if len(worker_shares(config, workers)) == 1:
        return run_suite(config)
    with RunFolder(config.out_dir) as folder:
        out = Path(config.out_dir)
        merged = AttemptLog.for_folder(out)
        meta = {**_meta(config), "workers": workers}
        _check_settings(folder, config, merged, meta)
        left = _rows_left(config, merged)
        shares = worker_shares(dataclasses.replace(config, tasks=left), workers) if left else []
        # Fail here, before any process starts or any robot moves, if a model cannot be loaded.
        for mode in config.perceptions:
            config.factory(mode).prepare()
        if shares:
            _run_shares(shares)  # workers die with this process (killed included)
        share_records = [r for share in shares for r in AttemptLog.for_folder(share.out_dir).records
                         if r["task"] in share.tasks]
        ran = {r["task"] for r in share_records}  # a row comes wholly from one log: the share's, if it ran it
        write_log(out / LOG_NAME, [r for r in merged.records if r["task"] not in ran] + share_records)
        merged = AttemptLog.for_folder(out)
        acc = planner_row_accuracy()
        paths = write_report(merged, out, planner_row_acc=acc, meta=_run_meta(merged, meta))
    return _summary(merged, acc, meta, paths)


def _rows_left(config: SuiteConfig, log: AttemptLog) -> tuple[str, ...]:
    """The ids of `config`'s rows that still need an attempt in some perception mode, in table order."""
    return tuple(row.id for row in config.rows()
                 if any(attempts_needed(log.successes(row.id, m), config.attempts) for m in config.perceptions))


def merge_runs(run_dirs: Sequence[Path], out_dir: Path, meta: dict[str, Any] | None = None) -> dict[str, Path]:
    """One table from several runs (e.g. one folder per perception mode): their attempts are
    collected into `out_dir/results.jsonl` and `out_dir/suite.{md,json,png}` are written.

    A mode that appears in more than one run is refused (its attempts would be counted twice). Runs
    written before the JSON Lines log (a `results.json`) are read as well.
    """
    import json

    out_dir = Path(out_dir)
    records: list[dict[str, Any]] = []
    seen: dict[str, Path] = {}
    runs_meta: dict[str, Any] = {}
    for d in run_dirs:
        log = AttemptLog.for_folder(d)
        if not log.records:
            raise ValueError(f"{d} has no attempts (no {LOG_NAME} or results.json, or an empty one)")
        for mode in log.perceptions():
            if mode in seen:
                raise ValueError(f"perception {mode!r} is in both {seen[mode]} and {d}; merge one run per mode")
            seen[mode] = Path(d)
        records.extend(log.records)
        summary_path = Path(d) / "suite.json"
        if summary_path.is_file():
            runs_meta[str(d)] = json.loads(summary_path.read_text(encoding="utf-8")).get("meta", {})
    with RunFolder(out_dir):
        write_log(out_dir / LOG_NAME, records)
        return write_report(AttemptLog.for_folder(out_dir), out_dir, planner_row_acc=planner_row_accuracy(),
                            meta={**(meta or {}), "runs": runs_meta})


def _run_meta(log: AttemptLog, meta: dict[str, Any]) -> dict[str, Any]:
    """`meta` plus the commits the logged attempts came from (a resumed run may span several)."""
    commits = sorted({str(r.get("commit")) for r in log.records if r.get("commit")})
    return {**meta, "attempt_commits": commits}


def _meta(config: SuiteConfig) -> dict[str, Any]:
    import subprocess

    try:
        where = Path(__file__).resolve().parent
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                timeout=5, cwd=where).stdout.strip() or None
        # ":/" anchors the pathspec at the repository root (a plain "langservo" is relative to cwd).
        dirty = subprocess.run(["git", "status", "--porcelain", "--", ":/langservo"], capture_output=True,
                               text=True, timeout=5, cwd=where).stdout.strip()
        if commit and dirty:
            commit += "+uncommitted"
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"image_size": config.image_size, "attempts": config.attempts, "seed": config.seed,
            "planner": config.planner, "model_dir": config.model_dir, "dtype": config.dtype,
            "threads": config.threads, "perception_latency": config.perception_latency, "async": config.background,
            "commit": commit, "numpy": np.__version__, "cpu": cpu_name()}

