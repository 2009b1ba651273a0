"""`langservo servo`, `langservo suite` and `langservo demo`.

Heavy modules (torch, pybullet, matplotlib) are imported inside the handlers: the CLI imports
every commands module to build its parser.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

# The paper's first pick-and-place row, from a start the built-in model succeeds from on this machine
# (seed 1, top view). It is a showcase, not a measure: of seeds 0-3 the current model succeeds from 1
# and 3 (0 loses the bowl in the place stage, 2 does not find the strawberry), while the suite's random
# starts give the row's rate (docs/results/suite.md). Choose the start with --seed / --view.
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
    from langservo.suite import load_tasks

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
        + " (`langservo suite --help`, langservo/suite/paper_tasks.csv)"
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
    return f"[{stage.name}] {constraints} on {', '.join(stage.prompts.values())}: {servo}{prim} ({stage.duration_s:.1f} s)"


def prepare_servo(args: argparse.Namespace, task_text: str) -> tuple[Any, Any, Any]:
    """(perception factory, planner, suite row) for a run, before any scene is built.

    The model first: an unreadable model folder raises `PerceptionSetupError` before any scene or
    arm motion; a task without a simulated scene raises ValueError naming the known ones.
    """
    from langservo.pipeline.frontends import PerceptionFactory

    factory = PerceptionFactory(args.perception, args.model, args.dtype, threads=args.threads).prepare()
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


def servo_once(args: argparse.Namespace, task_text: str, out_dir: Path, video: Path | None) -> tuple[int, dict]:
    """Plan, build the scene, servo, record; returns (exit code, JSON log)."""
    from langservo.pipeline.frontends import PerceptionSetupError

    try:
        factory, planner, row = prepare_servo(args, task_text)
    except PerceptionSetupError as exc:
        print(f"error: {exc}", file=sys.stderr)
        print("stopped before the robot moved", file=sys.stderr)
        return 2, {}
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2, {}
    record = run_servo(args, task_text, (factory, planner, row), out_dir, video)
    paths = record["outputs"]
    verdict = "success" if record["success"] else "FAILED"
    print(f"{verdict}: {record['reason']}")
    print(f"video: {paths['video'] or '(none)'}")
    print(f"plot: {', '.join(paths['plots']) or '(none: no servo iterations)'}")
    print(f"log: {paths['log']}")
    return (0 if record["success"] else 1), record


def run_servo(args: argparse.Namespace, task_text: str, prepared: tuple[Any, Any, Any], out_dir: Path,
              video: Path | None, on_frame: Any = None, log: Any = None) -> dict:
    """Run one prepared task (`prepare_servo`) in a new simulated world; returns the JSON log.

    The video shows the eye-in-hand overlay beside a third-person view of the arm. `on_frame(event,
    frame)` is called every control iteration with the `StepEvent` and that video frame (None
    without a video); an exception it raises ends the attempt (the web page's cancel button).
    `log(line)` gets the progress lines (default: print).
    """
    from tqdm import tqdm

    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world
    from langservo.pipeline.recording import VideoRecorder
    from langservo.pipeline.results import write_json_atomic
    from langservo.pipeline.runner import TaskRunConfig, run_task
    from langservo.pipeline.video import SideBySide

    log = log or (lambda line: print(line, flush=True))
    factory, planner, row = prepared
    config = TaskRunConfig()
    world = make_sim_world(args.image_size, args.seed)
    try:
        env = SimTaskEnvironment.reset(world, row.id, args.seed, view=args.view)
        recorder = VideoRecorder(video) if video is not None else None
        frames = SideBySide(world) if video is not None else None
        bars: dict[str, Any] = {}

        def on_step(ev: Any) -> None:
            bar = bars.get(ev.stage)
            if bar is None:
                for other in bars.values():
                    other.close()
                bar = bars[ev.stage] = tqdm(total=config.servo.max_iterations, desc=ev.stage, unit="it",
                                            leave=False, file=sys.stderr, dynamic_ncols=True)
            norm = ev.record.error_norm
            bar.set_postfix_str("lost" if ev.record.lost else f"|e|={norm:.2f}")
            bar.update(1)
            frame = frames.frame(ev) if frames is not None else None
            if recorder is not None:
                recorder.add(frame)
            if on_frame is not None:
                on_frame(ev, frame)

        def on_stage(stage: Any) -> None:
            if stage.name in bars:
                bars[stage.name].close()
            log(_stage_line(stage))

        log(f"task: {task_text!r} -> scene {row.id} ({row.target}), {env.scene.view} view, "
            f"perception {args.perception}")
        result = run_task(task_text, env, factory.for_env(env), planner=planner, config=config,
                          on_step=on_step, on_stage=on_stage)
        for bar in bars.values():
            bar.close()
        facts = env.describe()
    finally:
        world.close()
    paths = _write_outputs(result, row, out_dir, recorder)
    record = {"task_text": task_text, "scene": row.id, "perception": args.perception, "seed": args.seed,
              "image_size": args.image_size, "start": facts, **result.to_dict(), "outputs": paths}
    write_json_atomic(out_dir / "servo.json", record)
    return record


def _write_outputs(result: Any, row: Any, out_dir: Path, recorder: Any) -> dict[str, Any]:
    """Write the video and one error plot per servoed stage; returns their paths (and the log's)."""
    from langservo.control import plot_history

    out_dir.mkdir(parents=True, exist_ok=True)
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


def _cmd_servo(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else DEFAULT_SERVO_OUT / time.strftime("%Y%m%d-%H%M%S")
    video = Path(args.video) if args.video else (None if args.no_video else out / "servo.mp4")
    code, _ = servo_once(args, args.task, out, video)
    return code


def _cmd_demo(args: argparse.Namespace) -> int:
    args.task = args.task or DEMO_TASK
    out = Path(args.out)
    code, _ = servo_once(args, args.task, out, out / "demo.mp4")
    return code


# --- suite -----------------------------------------------------------------------------------
def _cmd_suite(args: argparse.Namespace) -> int:
    from langservo.pipeline.frontends import PerceptionSetupError
    from langservo.pipeline.suite import SuiteConfig, merge_runs, run_suite, run_suite_parallel

    if args.merge:
        try:
            paths = merge_runs([Path(d) for d in args.merge], Path(args.out))
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(json.dumps({k: str(v) for k, v in paths.items()}))
        return 0
    tasks = tuple(t for chunk in (args.tasks or []) for t in chunk.split(",") if t)
    try:
        config = SuiteConfig(perceptions=tuple(args.perception or ["oracle"]), tasks=tasks, attempts=args.attempts,
                             seed=args.seed, out_dir=Path(args.out), video=args.video, image_size=args.image_size,
                             model_dir=args.model, dtype=args.dtype, planner=args.planner, threads=args.threads)
    except (ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.workers < 1:
        print(f"error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    try:
        if args.workers > 1:
            summary = run_suite_parallel(config, args.workers)
        else:
            summary = run_suite(config, log=lambda line: print(line, flush=True))
    except PerceptionSetupError as exc:
        print(f"error: {exc}", file=sys.stderr)
        print("stopped before the robot moved", file=sys.stderr)
        return 2
    for mode, avg in summary["average_success"].items():
        print(f"{mode}: average success {100 * avg:.1f}% over {summary['targets_run'][mode]} targets")
    print(json.dumps(summary["paths"]))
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
                       help=f"saliency from CLIPU2Net, ground-truth masks, or KLT tracking (default {default_perception})")
    p.add_argument("--model", metavar="DIR", help="CLIPU2Net checkpoint folder (default: the built-in model)")
    p.add_argument("--dtype", choices=("bf16", "fp32"), default="fp32",
                   help="model inference precision (default fp32: the compact built-in model ran 0.85x slower under bf16 autocast here)")
    p.add_argument("--threads", type=int, metavar="N",
                   help="torch CPU threads for the model (default: half the cores; more threads than free "
                        "cores make torch much slower on a shared machine)")
    p.add_argument("--seed", type=int, default=default_seed, help=f"scene and start-pose seed (default {default_seed})")
    p.add_argument("--image-size", type=_image_size, default=336, metavar="N", help="camera image side in px (default 336)")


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
                                          "attempt to OUT/results.json (a rerun resumes), table in OUT/suite.md/.json/.png.")
    u.add_argument("--perception", action="append", choices=("model", "oracle", "classical"),
                   help="perception mode; repeat for several (default oracle)")
    u.add_argument("--tasks", action="append", metavar="IDS", help="task ids, comma separated (default all 46)")
    u.add_argument("--attempts", type=int, default=3, help="attempts per target, 1..3 (default 3)")
    u.add_argument("--out", metavar="DIR", default=str(Path("docs") / "results" / "runs" / "latest"),
                   help="output folder (default docs/results/runs/latest)")
    u.add_argument("--video", action="store_true", help="write a video per attempt under OUT/videos/")
    u.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes, each over an interleaved share of the targets (default 1; rerun with the "
                        "same N to resume; give --threads so that N x threads <= cores)")
    u.add_argument("--merge", nargs="+", metavar="RUN_DIR",
                   help="run nothing: merge the results.json of these runs (one per mode) into OUT's table")
    _common(u, None)
    u.add_argument("--planner", choices=("rules", "table", "llm"), default="rules",
                   help="rules: plan from the task text (default); table: the table's constraints; "
                        "llm: an OpenAI-compatible model configured by LANGSERVO_LLM_* / OPENAI_* variables")
    u.set_defaults(func=_cmd_suite)
