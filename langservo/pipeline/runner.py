"""From a task in words to a finished task: plan, servo each stage, run its primitive, check.

    from langservo.pipeline import run_task, TaskRunConfig, SimTaskEnvironment
    result = run_task("put the lemon in the bowl", env, perception)   # rule planner by default
    result.success, result.reason, [s.name for s in result.stages], result.history

Stages (paper, "Attention Interaction"):
1. grasp: object-gripper interaction on the object to pick up (l1 when something is carried,
   else the target l2) with `plan.grasp_constraints`; UIBVS until the error is within tolerance;
   then the finishing primitive (grasp and lift, or pull for pull-open).
2. place / pour (object-object tasks only): move to the viewing pose, then object-object
   interaction with `plan.place_constraints`, the carried object's features computed once and
   the target's every frame; UIBVS; then the place or pour primitive.
Finally the environment's success check.

Every failure (planner error, lost target, divergence, timeout, grasp slip, an exception inside
the attempt) ends the attempt with a reason in `TaskResult.reason`; `run_task` never raises for
them. The servo stage sees only camera images and the robot; ground truth stays in the primitives
and the success check of the environment.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from langservo.control import ServoResult, StepRecord, UIBVS
from langservo.geometry import SaliencyFeatures, error_layout, project_onto_line, tolerances_for
from langservo.geometry.spec import ConstraintSpec
from langservo.perception import Perception
from langservo.pipeline.axes import AxisSubsetRobot, stage_axes
from langservo.pipeline.environment import PrimitiveOutcome, TaskEnvironment
from langservo.pipeline.run_config import PANDA_SERVO, TaskRunConfig
from langservo.pipeline.stages import OnStep, Stage, StageSpec, StepEvent, build_stage, stage_specs
from langservo.planning import Plan

__all__ = [
    "PANDA_SERVO",
    "RunInterrupted",
    "StageResult",
    "StepEvent",
    "TaskResult",
    "TaskRunConfig",
    "aligned_pixel",
    "check_run_arguments",
    "run_task",
]

# The default of `run_task(config=...)`: one shared instance is safe, TaskRunConfig is frozen.
DEFAULT_RUN_CONFIG = TaskRunConfig()


@dataclass
class StageResult:
    """One servo stage and the primitive that finished it (None where the stage did not get there)."""

    name: str
    prompts: dict[str, str]
    constraints: list[ConstraintSpec]
    axes: tuple[str, ...]
    tolerance: np.ndarray
    servo: ServoResult | None = None
    primitive: PrimitiveOutcome | None = None
    pixel: tuple[float, float] | None = None
    duration_s: float = 0.0
    note: str = ""
    perception: dict[str, Any] | None = None  # a front-end's own record of the stage (`stage_log`), if it keeps one

    @property
    def parts(self) -> list[tuple[ConstraintSpec, slice]]:
        return error_layout(self.constraints)[0]

    @property
    def iterations(self) -> int:
        return self.servo.iterations if self.servo is not None else 0

    def to_dict(self) -> dict[str, Any]:
        s = self.servo
        return {
            "name": self.name,
            "prompts": self.prompts,
            "constraints": [c.kind for c in self.constraints],
            "axes": list(self.axes),
            "tolerance": self.tolerance.tolist(),
            "servo": None if s is None else {
                "converged": bool(s.converged),
                "reason": str(s.reason),
                "iterations": int(s.iterations),
                "exploration_moves": int(s.exploration_moves),
                "reestimations": int(s.reestimations),
                "predicted_frames": int(s.predicted_frames),
                "final_error": None if s.final_error is None else [float(x) for x in s.final_error],
                "error_norms": [None if not np.isfinite(n) else round(float(n), 4) for n in s.error_norms],
                "jacobian_cond": [None if not np.isfinite(r.jacobian_cond) else round(float(r.jacobian_cond), 2)
                                  for r in s.history],
            },
            "primitive": None if self.primitive is None else self.primitive.to_dict(),
            "pixel": None if self.pixel is None else [round(float(x), 2) for x in self.pixel],
            "duration_s": round(self.duration_s, 3),
            "note": self.note,
            **({} if self.perception is None else {"perception": self.perception}),
        }


@dataclass
class TaskResult:
    """Outcome of one task attempt."""

    success: bool
    reason: str
    plan: Plan | None
    stages: list[StageResult] = field(default_factory=list)
    duration_s: float = 0.0
    failed_stage: str | None = None  # "plan", "grasp", "place", "pour", "check"; None on success
    traceback: str | None = None

    @property
    def history(self) -> list[StepRecord]:
        """All servo iterations of all stages, in order."""
        return [r for s in self.stages if s.servo is not None for r in s.servo.history]

    def to_dict(self) -> dict[str, Any]:
        return {
            "success": bool(self.success),
            "reason": self.reason,
            "failed_stage": self.failed_stage,
            "plan": None if self.plan is None else self.plan.to_dict(),
            "stages": [s.to_dict() for s in self.stages],
            "iterations": {s.name: s.iterations for s in self.stages},
            "duration_s": round(self.duration_s, 3),
            "traceback": self.traceback,
        }


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM made KeyboardInterrupt) during `run_task`: `result` holds what ran, the stage it
    stopped in marked "interrupted". A KeyboardInterrupt still, so a suite stops and records nothing."""

    def __init__(self, result: "TaskResult") -> None:
        super().__init__(result.reason)
        self.result = result


class _AttemptFailed(Exception):
    """Ends an attempt with a reason (internal control flow of `run_task`)."""

    def __init__(self, stage: str, reason: str) -> None:
        super().__init__(reason)
        self.stage = stage
        self.reason = reason


def _on_segment(point: np.ndarray, f: SaliencyFeatures, inner: float = 0.8) -> np.ndarray:
    """`point` projected onto the line of `f`, kept on the central `inner` part of its endpoint
    segment: the endpoints lie 2 sigma out, past the ends of a uniform bar (+-0.58 of its length),
    so the central 80% stays on the region."""
    foot = project_onto_line(point, f.line)
    a, b = f.endpoints
    d = b - a
    n2 = float(d @ d)
    if n2 < 1e-9:
        return np.asarray(f.point, dtype=float)
    margin = (1.0 - inner) / 2
    t = float(np.clip((foot - a) @ d / n2, margin, 1.0 - margin))
    return a + t * d


def aligned_pixel(specs: Sequence[ConstraintSpec], source: SaliencyFeatures | None,
                  target: SaliencyFeatures | None) -> tuple[float, float] | None:
    """Where the servo aligned things, for the primitive's ray: the source point (gripper f1 or the
    carried object's centroid) when a p2p constraint holds it on the target; with line constraints
    only, that point's foot on the target's line segment. None when features are missing."""
    if source is None or source.lost:
        return None
    point = np.asarray(source.point, dtype=float)
    if any(s.kind == "p2p" for s in specs) or target is None or target.lost:
        return float(point[0]), float(point[1])
    p = _on_segment(point, target)
    return float(p[0]), float(p[1])


def _image_size(image: np.ndarray) -> tuple[int, int]:
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"camera images must be (H, W, 3) RGB, got shape {image.shape}")
    return int(image.shape[1]), int(image.shape[0])


def check_run_arguments(task: Any, env: Any, perception: Any, planner: Any, config: Any) -> None:
    """TypeError / ValueError for arguments no attempt can run with: a programming error is raised at
    once, while a task that fails stays a result. A given Plan is validated again here, as a plain
    dataclass can be changed after it was checked (`plan.context = "juggle"`)."""
    if isinstance(task, Plan):
        task.validate()
    elif not isinstance(task, str):
        raise TypeError(f"task must be the task text (str) or a Plan, got {type(task).__name__}")
    elif not task.strip():
        raise ValueError("task is empty: give the task in words, e.g. 'put the lemon in the bowl', or a Plan")
    missing = [m for m in ("camera_image", "grasp", "check", "robot") if not hasattr(env, m)]
    if missing:
        raise TypeError(f"env must be a TaskEnvironment (camera_image, robot, grasp, place, check, ...); "
                        f"{type(env).__name__} has no {', '.join(missing)}")
    if not callable(getattr(perception, "saliency", None)) or not callable(getattr(perception, "reset", None)):
        raise TypeError(f"perception must be a Perception (saliency(image, prompts), reset()), "
                        f"got {type(perception).__name__}")
    if isinstance(task, str) and planner is not None and not callable(getattr(planner, "plan", None)):
        raise TypeError(f"planner must have plan(text, image), got {type(planner).__name__}")
    if not isinstance(config, TaskRunConfig):
        raise TypeError(f"config must be a TaskRunConfig, got {type(config).__name__}")


def run_task(
    task: str | Plan,
    env: TaskEnvironment,
    perception: Perception,
    planner: Any = None,
    config: TaskRunConfig = DEFAULT_RUN_CONFIG,
    on_step: OnStep | None = None,
    on_stage: Callable[[StageResult], None] | None = None,
) -> TaskResult:
    """Run one task attempt in `env` and return what happened (never raises for a failed attempt).

    Args:
        task: the task in words (planned with `planner`, the rule planner by default, from the text and
            the first camera image), or a ready `Plan`.
        env: the world (`TaskEnvironment`): robot, primitives, success check.
        perception: saliency maps from images and prompts (model, oracle or classical).
        planner: anything with `plan(text, image) -> Plan`; None = `RulePlanner()`.
        config: servo settings, tolerances and the stages' rules.
        on_step: called with a `StepEvent` every control iteration (videos, progress bars).
        on_stage: called with each `StageResult` when the stage ends (one line per stage in the CLI).

    Raises TypeError / ValueError for unusable arguments (`check_run_arguments`) before anything moves.
    """
    check_run_arguments(task, env, perception, planner, config)
    t0 = time.perf_counter()
    stages: list[StageResult] = []
    plan: Plan | None = task if isinstance(task, Plan) else None
    current = "plan"
    try:
        image = env.camera_image()
        size = _image_size(image)
        if plan is None:
            plan = _make_plan(str(task), planner, image)
        for spec in stage_specs(plan):
            if spec.carries:
                if config.check_holding and not env.holding():
                    raise _AttemptFailed(stages[-1].name, "grasp slip: nothing is held after the grasp")
                current = spec.name
                size = _view_carried_target(env, spec.name)
            current = spec.name
            _run_stage(spec, env, perception, size, config, stages, on_step, on_stage)
        return _finish(plan, stages, env, t0)
    except _AttemptFailed as failed:
        return TaskResult(False, failed.reason, plan, stages, time.perf_counter() - t0, failed.stage)
    except KeyboardInterrupt as stop:
        if stages and stages[-1].name == current:
            stages[-1].note = "; ".join(filter(None, [stages[-1].note, "interrupted"]))
        raise RunInterrupted(TaskResult(False, f"interrupted in the {current} stage", plan, stages,
                                        time.perf_counter() - t0, current)) from stop
    except Exception as exc:  # anything inside an attempt is recorded, never raised to the suite
        return TaskResult(False, f"error in the {current} stage: {type(exc).__name__}: {exc}", plan, stages,
                          time.perf_counter() - t0, current, traceback.format_exc())
    finally:
        try:
            env.robot.stop()
        except Exception:  # noqa: BLE001 - a failing stop must not hide the attempt's result
            pass


def _make_plan(text: str, planner: Any, image: np.ndarray) -> Plan:
    """The plan of `text` from `planner` (the rule planner when None); `_AttemptFailed` when it fails."""
    try:
        if planner is None:
            from langservo.planning import RulePlanner

            planner = RulePlanner()
        return planner.plan(text, image)
    except Exception as exc:
        raise _AttemptFailed("plan", f"planner error: {type(exc).__name__}: {exc}") from exc


def _view_carried_target(env: TaskEnvironment, name: str) -> tuple[int, int]:
    """Move to the viewing pose of a stage that carries the held object; the new camera image's size."""
    moved = env.view_place_target()
    if not moved.ok:
        raise _AttemptFailed(name, f"{name} stage: {moved.reason}")
    return _image_size(env.camera_image())


def _run_stage(spec: StageSpec, env: TaskEnvironment, perception: Perception, size: tuple[int, int],
               config: TaskRunConfig, stages: list[StageResult], on_step: OnStep | None,
               on_stage: Callable[[StageResult], None] | None) -> None:
    """Build the stage `spec`, record it in `stages`, servo it and run its primitive; raises
    `_AttemptFailed` when either fails."""
    stage = build_stage(spec, env, perception, size, config, on_step)
    constraints = list(spec.constraints)
    axes = stage_axes(constraints, env.robot, config.point_axes, config.rotation_axis)
    tol = tolerances_for(constraints, px=config.pixel_tolerance(size[0]), sine=config.tolerance_sine)
    result = StageResult(spec.name, spec.prompts, constraints, axes, tol)
    stages.append(result)
    t0 = time.perf_counter()
    # A new stage starts from a new view: trackers re-annotate, as a user of the classical
    # interface would mark the new target.
    perception.reset()
    try:
        result.servo = _servo(stage, env.robot, axes, config, tol)
        result.note = _stage_note(stage, result.servo)
        if not result.servo.converged:
            raise _AttemptFailed(spec.name, f"{spec.name} stage: servo {result.servo.reason} after "
                                            f"{result.servo.iterations} iterations")
        if spec.carries and config.check_holding and not env.holding():
            raise _AttemptFailed(spec.name, f"grasp slip: the carried object was lost during the {spec.name} stage")
        result.pixel = aligned_pixel(constraints, *stage.aligned_features())
        result.primitive = stage.primitive(result.pixel)
        if not result.primitive.ok:
            raise _AttemptFailed(spec.name, f"{spec.name} stage: {result.primitive.reason}")
    finally:
        result.duration_s = time.perf_counter() - t0
        stage_log = getattr(perception, "stage_log", None)  # e.g. the background front-end's model latencies
        if callable(stage_log):
            result.perception = stage_log()
        if on_stage is not None:
            on_stage(result)


def _servo(stage: Stage, robot: Any, axes: tuple[str, ...], config: TaskRunConfig,
           tolerance: np.ndarray) -> ServoResult:
    view = AxisSubsetRobot(robot, axes) if robot.control_space == "cartesian" else robot
    controller = UIBVS(config.servo_for(axes, robot.control_space))
    return controller.run(view, stage.measure, tolerance, on_step=stage.step, occluded=stage.target_occluded,
                          restarted=stage.restarted)


def _stage_note(stage: Stage, servo: ServoResult) -> str:
    """What the stage's record says besides its numbers: the rules that stood in for a measurement."""
    notes = []
    if stage.state.carried_fallback_used:
        notes.append("the carried object was not segmented: the gripper's point stood in for it")
    if stage.state.hidden_frames:
        notes.append("the target ended hidden behind the carried object (taken as aligned)")
    if servo.predicted_frames:
        notes.append(f"the target was hidden for {servo.predicted_frames} frames "
                     "(servoed on the Jacobian's prediction)")
    return "; ".join(notes)


def _finish(plan: Plan, stages: list[StageResult], env: TaskEnvironment, t0: float) -> TaskResult:
    ok, why = env.check()
    return TaskResult(bool(ok), why, plan, stages, time.perf_counter() - t0, None if ok else "check")
