"""`langservo servo`, `langservo suite` and `langservo demo`.

Heavy modules (torch, pybullet, matplotlib) are imported inside the handlers: the CLI imports
every commands module to build its parser.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

from langservo.pipeline.runfolder import DEFAULT_SUITE_OUT
from langservo.pixels import REFERENCE_WIDTH

# The paper's first pick-and-place row from one fixed start (seed 1, top view): a showcase, not a
# measure; the suite's random starts give the row's rate (docs/results/suite.md). Choose the start
# with --seed / --view.
DEMO_TASK = "put the strawberry in the bowl"
DEMO_SEED = 1
DEFAULT_SERVO_OUT = Path("runs") / "servo"


# --- choosing the simulated scene for a task text ---------------------------------------------
def _norm(text: str) -> str:
    words = re.sub(r"[^a-z0-9 ]+", " ", text.lower()).split()
    return " ".join(words[1:] if words[:1] == ["the"] else words)


def task_row_for(text: str, plan: Any | None = None) -> Any:
    """The suite row whose scene fits `text`: its task text or target named exactly, else the row
    whose prompts (and context) equal the plan's. ValueError saying what is known otherwise."""
    from langservo.tasktable import load_tasks

    rows = load_tasks()
    key = _norm(text)
    for r in rows:
        if _norm(r.task_text) == key or _norm(r.target) == key or r.id == text.strip():
            return r
    if plan is not None:
        carried = (plan.prompts.carried or "").lower()
        target = plan.prompts.target.lower()
        for r in rows:
            if r.context == plan.context and r.prompt_target.lower() == target and r.prompt_carried.lower() == carried:
                return r
        for r in rows:
            grasp = (r.prompt_carried or r.prompt_target).lower()
            if r.context == plan.context and grasp == (carried or target):
                return r
    raise ValueError(
        f"no simulated scene for {text!r}: the simulator builds the scenes of the suite's 46 targets; "
        "name one of them, e.g. " + "; ".join(repr(r.task_text) for r in rows[::9])
        + " (`langservo suite --help`, langservo/tasktable/paper_tasks.csv)"
    )


def _planner(args: argparse.Namespace) -> Any:
    from langservo.planning import make_planner

    if args.planner == "rules":
        return make_planner("rules")
    return make_planner("llm", model=args.llm_model, base_url=args.base_url, api_key=args.api_key,
                        fallback=args.llm_fallback)


# --- servo -----------------------------------------------------------------------------------
def _stage_line(stage: Any) -> str:
    s = stage.servo
    if s is None:
        servo = "not run"
    elif s.converged:
        servo = f"converged in {s.iterations} iterations"
    else:
        servo = f"servo {s.reason} after {s.iterations} iterations"
    prim = "" if stage.primitive is None else f"; {stage.primitive.reason}"
    constraints = " ".join(c.kind for c in stage.constraints)
    return (f"[{stage.name}] {constraints} on {', '.join(stage.prompts.values())}: "
            f"{servo}{prim} ({stage.duration_s:.1f} s)")


def check_outputs(out_dir: Path, video: Path | None) -> str | None:
    """What is wrong with the output paths (None when they can be written; nothing is created): checked
    before the robot moves, so that a finished run is never lost to an unwritable path."""
    from langservo.pipeline.videofile import VIDEO_SUFFIXES

    if out_dir.exists() and not out_dir.is_dir():
        return f"--out {out_dir} is a file, not a folder; give a folder for servo.json, the plots and the video"
    if video is not None:
        if video.suffix.lower() not in VIDEO_SUFFIXES:
            return f"--video {video} must end in {' or '.join(VIDEO_SUFFIXES)} (or pass --no-video)"
        if video.is_dir():
            return f"--video {video} is a folder; give a file name ending in {' or '.join(VIDEO_SUFFIXES)}"
    for folder in [out_dir] + ([] if video is None else [video.parent]):
        existing = next(p for p in [folder, *folder.absolute().parents] if p.exists())  # what mkdir starts from
        if not existing.is_dir():
            return f"cannot create the output folder {folder}: {existing} is a file"
        if not os.access(existing, os.W_OK | os.X_OK):
            return f"cannot write into {existing}; choose another --out / --video"
    return None


def _servo_log(task_text: str, row: Any, args: argparse.Namespace, facts: Any, result: Any, status: str,
               paths: dict[str, Any]) -> dict[str, Any]:
    """servo.json's content; `status` is "running" (written after each stage), "interrupted" or "done"."""
    return {"task_text": task_text, "scene": row.id, "perception": args.perception, "seed": args.seed,
            "perception_latency": args.perception_latency, "async": args.async_perception,
            "image_size": args.image_size, "status": status, "start": facts, **result.to_dict(), "outputs": paths}


def _write_outputs(out_dir: Path, row: Any, result: Any, recorder: Any) -> dict[str, Any]:
    """The video and one error plot per servoed stage; returns their paths (and the log's)."""
    from langservo.control import plot_history

    paths: dict[str, Any] = {"video": None, "plots": [], "log": str(out_dir / "servo.json")}
    if recorder is not None:
        written = recorder.write()
        paths["video"] = None if written is None else str(written)
    for stage in result.stages:
        if stage.servo is not None and stage.servo.history:
            png = out_dir / f"errors_{stage.name}.png"
            plot_history(stage.servo.history, png, parts=stage.parts,
                         title=f"{row.id} {stage.name}: " + " ".join(c.kind for c in stage.constraints))
            paths["plots"].append(str(png))
    return paths


def prepare_servo(args: argparse.Namespace, task_text: str, out_dir: Path | None = None,
                  video: Path | None = None) -> tuple[Any, Any, Any]:
    """(perception factory, planner, scene row) for a run, or ValueError / PerceptionSetupError saying
    what is wrong (the output paths, when given, the model, the task); nothing has moved yet."""
    from langservo.pipeline.perception_setup import PerceptionFactory

    if out_dir is not None:
        problem = check_outputs(out_dir, video)
        if problem is not None:
            raise ValueError(problem)
    # The model first: an unreadable model folder stops here, before any scene or arm motion.
    factory = PerceptionFactory(args.perception, args.model, args.dtype, threads=args.threads,
                                latency=args.perception_latency, background=args.async_perception).prepare()
    planner = _planner(args)
    try:
        row = task_row_for(task_text)
    except ValueError:
        # A reworded task: plan it (text only) to find the scene with the same prompts. The
        # attempt plans again with the first camera image, as the paper's planner does.
        try:
            plan_for_scene = planner.plan(task_text)
        except Exception as exc:  # noqa: BLE001 - any planner failure: say so and stop
            raise ValueError(f"cannot plan {task_text!r}: {exc}") from exc
        row = task_row_for(task_text, plan_for_scene)
    return factory, planner, row


class _Progress:
    """The servo run's callbacks: a progress bar per stage, video frames (the eye-in-hand overlay beside
    a third-person view), one line per stage, and servo.json rewritten (status "running") as each
    stage ends. `on_frame(event, frame)` sees every iteration; an exception it raises ends the run."""

    def __init__(self, max_iterations: int, recorder: Any, frames: Any, write_partial: Any,
                 on_frame: Any = None, log: Any = None) -> None:
        self.max_iterations = max_iterations
        self.recorder = recorder
        self.frames = frames  # pipeline.overlay.SideBySide, or None without a video
        self.write_partial = write_partial  # called with the stages done so far
        self.on_frame = on_frame
        self.log = log or (lambda line: print(line, flush=True))
        self.bars: dict[str, Any] = {}
        self.done: list[Any] = []

    def on_step(self, ev: Any) -> None:
        from tqdm import tqdm

        bar = self.bars.get(ev.stage)
        if bar is None:
            self.close()
            bar = self.bars[ev.stage] = tqdm(total=self.max_iterations, desc=ev.stage, unit="it", leave=False,
                                             file=sys.stderr, dynamic_ncols=True)
        bar.set_postfix_str("lost" if ev.record.lost else f"|e|={ev.record.error_norm:.2f}")
        bar.update(1)
        frame = self.frames.frame(ev) if self.frames is not None else None
        if self.recorder is not None:
            self.recorder.add(frame)
        if self.on_frame is not None:
            self.on_frame(ev, frame)

    def on_stage(self, stage: Any) -> None:
        if stage.name in self.bars:
            self.bars[stage.name].close()
        self.log(_stage_line(stage))
        self.done.append(stage)
        self.write_partial(list(self.done))

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def run_servo(args: argparse.Namespace, task_text: str, prepared: tuple[Any, Any, Any], out_dir: Path,
              video: Path | None, on_frame: Any = None, log: Any = None) -> dict[str, Any]:
    """Run one prepared task (`prepare_servo`) in a new simulated world; returns servo.json's content.
    servo.json is written after every stage and at the end; on Ctrl-C its status is "interrupted"
    with the stage it stopped in named. `log(line)` gets the progress lines (default: print)."""
    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world
    from langservo.pipeline.videofile import VideoRecorder
    from langservo.pipeline.results import write_json_atomic
    from langservo.pipeline.runner import RunInterrupted, TaskResult, TaskRunConfig, run_task
    from langservo.pipeline.overlay import SideBySide

    factory, planner, row = prepared
    out_dir.mkdir(parents=True, exist_ok=True)
    config = TaskRunConfig()
    world = make_sim_world(args.image_size, args.seed)
    recorder = VideoRecorder(video) if video is not None else None
    log_path = out_dir / "servo.json"
    try:
        env = SimTaskEnvironment.reset(world, row.id, args.seed, view=args.view)
        facts = env.describe()
        progress = _Progress(config.servo.max_iterations, recorder, SideBySide(world) if video is not None else None,
                             lambda stages: write_json_atomic(log_path, _servo_log(
                                 task_text, row, args, facts, TaskResult(False, "running", None, stages),
                                 "running", {})),
                             on_frame=on_frame, log=log)
        progress.log(f"task: {task_text!r} -> scene {row.id} ({row.target}), {env.scene.view} view, "
                     f"perception {args.perception}")
        status = "done"
        try:
            result = run_task(task_text, env, factory.for_env(env), planner=planner, config=config,
                              on_step=progress.on_step, on_stage=progress.on_stage)
        except RunInterrupted as stop:
            result, status = stop.result, "interrupted"
        progress.close()
    finally:
        world.close()
    record = _servo_log(task_text, row, args, facts, result, status, _write_outputs(out_dir, row, result, recorder))
    write_json_atomic(log_path, record)
    return record


def servo_once(args: argparse.Namespace, task_text: str, out_dir: Path, video: Path | None) -> tuple[int, dict]:
    """Plan, build the scene, servo, record; returns (exit code, JSON log)."""
    from langservo.pipeline.perception_setup import PerceptionSetupError

    try:
        prepared = prepare_servo(args, task_text, out_dir, video)
    except (ValueError, PerceptionSetupError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        print("stopped before the robot moved", file=sys.stderr)
        return 2, {}
    record = run_servo(args, task_text, prepared, out_dir, video)
    log_path = record["outputs"]["log"]
    if record["status"] == "interrupted":
        print(f"interrupted in the {record['failed_stage']} stage; log: {log_path}", file=sys.stderr)
        return 130, record
    print(f"{'success' if record['success'] else 'FAILED'}: {record['reason']}")
    print(f"video: {record['outputs']['video'] or '(none)'}")
    print(f"plot: {', '.join(record['outputs']['plots']) or '(none: no servo iterations)'}")
    print(f"log: {log_path}")
    return (0 if record["success"] else 1), record


def _cmd_servo(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else DEFAULT_SERVO_OUT / time.strftime("%Y%m%d-%H%M%S")
    video = Path(args.video) if args.video else (None if args.no_video else out / "servo.mp4")
    from langservo.pipeline.lifetime import sigterm_as_interrupt

    sigterm_as_interrupt()  # `kill` leaves a log as Ctrl-C does
    try:
        code, _ = servo_once(args, args.task, out, video)
    except KeyboardInterrupt:
        print("interrupted before the task started", file=sys.stderr)
        return 130
    return code


def _cmd_demo(args: argparse.Namespace) -> int:
    args.task = args.task or DEMO_TASK
    out = Path(args.out)
    code, _ = servo_once(args, args.task, out, out / "demo.mp4")
    return code


# --- suite -----------------------------------------------------------------------------------
def _cmd_suite(args: argparse.Namespace) -> int:
    from langservo.pipeline.perception_setup import PerceptionSetupError
    from langservo.pipeline.seeds import merge_seed_runs, parse_seeds, seed_dirs
    from langservo.pipeline.suite_runner import SuiteConfig, merge_runs, planner_row_accuracy

    if args.merge:
        try:
            dirs = [Path(d) for d in args.merge]
            if any(seed_dirs(d) for d in dirs):
                paths = merge_seed_runs(dirs, Path(args.out), planner_row_acc=planner_row_accuracy())
            else:
                paths = merge_runs(dirs, Path(args.out))
        except ValueError as exc:  # RunFolderError included: a damaged log, a folder in use
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(json.dumps({k: str(v) for k, v in paths.items()}))
        return 0
    tasks = tuple(t for chunk in (args.tasks or []) for t in chunk.split(",") if t)
    try:
        config = SuiteConfig(perceptions=tuple(args.perception or ["oracle"]), tasks=tasks, attempts=args.attempts,
                             seed=args.seed, out_dir=Path(args.out), video=args.video, image_size=args.image_size,
                             model_dir=args.model, dtype=args.dtype, planner=args.planner, threads=args.threads,
                             allow_code_change=args.allow_code_change,
                             perception_latency=args.perception_latency, background=args.async_perception)
    except (ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.workers < 1:
        print(f"error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    from langservo.pipeline.lifetime import sigterm_as_interrupt
    from langservo.pipeline.results import RunFolderError

    sigterm_as_interrupt()
    try:
        seeds = parse_seeds(args.seeds) if args.seeds is not None else None
        if seeds is not None and args.seed != 0:
            raise ValueError("give either --seed or --seeds, not both")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        if seeds is None:
            return _print_summary(_run_one_seed(config, args.workers))
        return _run_seeds(config, seeds, args.workers)
    except PerceptionSetupError as exc:
        print(f"error: {exc}", file=sys.stderr)
        print("stopped before the robot moved", file=sys.stderr)
        return 2
    except RunFolderError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted: the finished attempts are in {args.out}; rerun the same command to resume",
              file=sys.stderr)
        return 130


def _run_one_seed(config: Any, workers: int) -> dict[str, Any]:
    from langservo.pipeline.suite_runner import run_suite, run_suite_parallel

    if workers > 1:
        return run_suite_parallel(config, workers)
    return run_suite(config, log=lambda line: print(line, flush=True))


def _print_summary(summary: dict[str, Any], prefix: str = "") -> int:
    for mode, avg in summary["average_success"].items():
        print(f"{prefix}{mode}: average success {100 * avg:.1f}% over {summary['targets_run'][mode]} targets")
    print(json.dumps(summary["paths"]))
    return 0


def _run_seeds(config: Any, seeds: tuple[int, ...], workers: int) -> int:
    """Each seed as its own resumable run in OUT/seed-<S>/, then OUT's table over the seeds."""
    import dataclasses

    from langservo.pipeline.seeds import seed_dir, write_seeds_report
    from langservo.pipeline.suite_runner import planner_row_accuracy

    for seed in seeds:
        one = dataclasses.replace(config, seed=seed, out_dir=seed_dir(config.out_dir, seed))
        _print_summary(_run_one_seed(one, workers), prefix=f"seed {seed}: ")
    paths = write_seeds_report({s: [seed_dir(config.out_dir, s)] for s in seeds}, Path(config.out_dir),
                               planner_row_acc=planner_row_accuracy(), meta={"seeds": list(seeds)})
    summary = json.loads(Path(paths["json"]).read_text(encoding="utf-8"))
    for mode, data in summary["modes"].items():
        a = data["average_success"]
        print(f"{mode}: mean success {100 * a['mean']:.1f}% over seeds {list(seeds)} "
              f"(min {100 * a['min']:.1f}%, max {100 * a['max']:.1f}%)")
    print(json.dumps({k: str(v) for k, v in paths.items()}))
    return 0


# --- parser ----------------------------------------------------------------------------------
def _image_size(text: str) -> int:
    n = int(text)
    if n < 64 or n % 8:
        raise argparse.ArgumentTypeError(f"--image-size must be a multiple of 8 and >= 64, got {n}")
    return n


def _common(p: argparse.ArgumentParser, default_perception: str | None, default_seed: int = 0) -> None:
    if default_perception is not None:
        p.add_argument("--perception", choices=("model", "oracle", "classical"), default=default_perception,
                       help="saliency from CLIPU2Net, ground-truth masks, or KLT tracking "
                            f"(default {default_perception})")
    p.add_argument("--model", metavar="DIR", help="CLIPU2Net checkpoint folder (default: the built-in model)")
    p.add_argument("--dtype", choices=("bf16", "fp32"), default="fp32",
                   help="model inference precision (default fp32: bf16 autocast does not speed the compact built-in "
                        "model up on a CPU)")
    p.add_argument("--threads", type=int, metavar="N",
                   help="torch CPU threads for the model (default: half the cores; more threads than free "
                        "cores make torch much slower on a shared machine)")
    p.add_argument("--seed", type=int, default=default_seed, help=f"scene and start-pose seed (default {default_seed})")
    p.add_argument("--image-size", type=_image_size, default=REFERENCE_WIDTH, metavar="N",
                   help=f"camera image side in px (default {REFERENCE_WIDTH})")
    p.add_argument("--perception-latency", type=_latency, metavar="SECONDS",
                   help="the segmenter's latency in simulated seconds: with --async its result for a frame arrives "
                        "this much later; without, the robot stands still this long each frame (default none)")
    p.add_argument("--async", dest="async_perception", action="store_true",
                   help="segmenter in the background, KLT tracking in between (model or oracle perception); "
                        "without --perception-latency the model runs on a worker thread at this machine's speed")


def _latency(text: str) -> float:
    from langservo.perception.latency import check_latency

    try:
        return check_latency(float(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--perception-latency: {exc}") from None


def _planner_options(p: argparse.ArgumentParser, choices: tuple[str, ...]) -> None:
    p.add_argument("--planner", choices=choices, default="rules", help="constraint planner (default rules)")
    g = p.add_argument_group("LLM planner (--planner llm, OpenAI-compatible)")
    g.add_argument("--llm-model", help="model name (env LANGSERVO_LLM_MODEL; default gpt-4o)")
    g.add_argument("--base-url", help="API base URL (env LANGSERVO_LLM_BASE_URL / OPENAI_BASE_URL)")
    g.add_argument("--api-key", help="API key (env OPENAI_API_KEY)")
    g.add_argument("--llm-fallback", choices=("rules",), help="use the rule planner when the LLM fails")


def register(subparsers: argparse._SubParsersAction) -> None:
    s = subparsers.add_parser("servo", help="run one task in the simulator: plan, servo, finish, check",
                              description="Plan a task from its text, servo each stage with UIBVS on the eye-in-hand "
                                          "view, run the finishing primitives and check success. Writes a video, "
                                          "error plots and a JSON log.")
    s.add_argument("--task", required=True, help='the task in words, e.g. "put the lemon in the bowl"')
    _common(s, "model")
    _planner_options(s, ("rules", "llm"))
    s.add_argument("--view", choices=("top", "front"), help="start view (default: random, as in the paper)")
    s.add_argument("--video", metavar="FILE", help="video path (.mp4 or .gif; default OUT/servo.mp4)")
    s.add_argument("--no-video", action="store_true", help="do not record a video")
    s.add_argument("--out", metavar="DIR", help="output folder (default runs/servo/<time>)")
    s.set_defaults(func=_cmd_servo)

    d = subparsers.add_parser("demo", help="one pick-and-place task with the built-in model (exit 0 iff success)",
                              description=f"Runs {DEMO_TASK!r} with CLIPU2Net perception and prints the outcome "
                                          "and the paths of the video and plots.")
    d.add_argument("--task", default=None, help=f"task text (default {DEMO_TASK!r})")
    _common(d, "model", default_seed=DEMO_SEED)
    _planner_options(d, ("rules", "llm"))
    d.add_argument("--view", choices=("top", "front"), default="top", help="start view (default top)")
    d.add_argument("--out", metavar="DIR", default=str(Path("runs") / "demo"), help="output folder (default runs/demo)")
    d.set_defaults(func=_cmd_demo)

    u = subparsers.add_parser("suite", help="the paper's 46-target robot-control table (resumable)",
                              description="Three attempts per target, the paper's scoring, results appended per "
                                          "attempt to OUT/results.jsonl (a rerun with the same settings resumes), "
                                          "table in OUT/suite.md/.json/.png.")
    u.add_argument("--perception", action="append", choices=("model", "oracle", "classical"),
                   help="perception mode; repeat for several (default oracle)")
    u.add_argument("--tasks", action="append", metavar="IDS", help="task ids, comma separated (default all 46)")
    u.add_argument("--attempts", type=int, default=3, help="attempts per target, 1..3 (default 3)")
    u.add_argument("--out", metavar="DIR", default=str(DEFAULT_SUITE_OUT),
                   help=f"output folder (default {DEFAULT_SUITE_OUT}, git-ignored)")
    u.add_argument("--video", action="store_true", help="write a video per attempt under OUT/videos/")
    u.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes, each over an interleaved share of the targets (default 1; rerun with the "
                        "same N to resume; give --threads so that N x threads <= cores)")
    u.add_argument("--merge", nargs="+", metavar="RUN_DIR",
                   help="run nothing: merge the attempt logs of these runs (one per mode) into OUT's table")
    u.add_argument("--allow-code-change", action="store_true",
                   help="resume OUT although its attempts ran under other code (the settings in OUT/run.json "
                        "must match otherwise; each attempt records its commit)")
    _common(u, None)
    u.add_argument("--seeds", metavar="LIST",
                   help="run every seed of LIST (e.g. 0-4 or 0,2,5), each in OUT/seed-<S>/, and write OUT's "
                        "table of the means over seeds with their range (instead of --seed)")
    u.add_argument("--planner", choices=("rules", "table", "llm"), default="rules",
                   help="rules: plan from the task text (default); table: the table's constraints; "
                        "llm: an OpenAI-compatible model configured by LANGSERVO_LLM_* / OPENAI_* variables")
    u.set_defaults(func=_cmd_suite)
