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

import dataclasses
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from langservo.control import ServoResult, StepRecord, UIBVS, UIBVSConfig
from langservo.control.config import AdaptiveGain
from langservo.geometry import (
    FeatureConfig,
    ObjectGripperInteraction,
    ObjectObjectInteraction,
    SaliencyFeatures,
    StackedError,
    error_layout,
    gripper_features,
    project_onto_line,
    tolerances_for,
)
from langservo.geometry.amodal import AmodalConfig, amodal_ellipse
from langservo.geometry.gating import GateConfig, gate_region, pixels_near
from langservo.geometry.spec import ConstraintSpec
from langservo.perception import Perception
from langservo.pipeline.axes import POINT_AXES, ROTATION_AXIS, AxisSubsetRobot, stage_axes
from langservo.pipeline.environment import PrimitiveOutcome, TaskEnvironment
from langservo.planning import Plan

# The paper's Panda set-up servoes at about 10 Hz; these are the controller settings tuned for it
# (Cartesian camera-frame velocities): a gain of 1.5 /s (15% of the error per 0.1 s step) rising to
# 3 /s near the goal, exploration moves of 1 cm / 0.06 rad that give well-conditioned Jacobians at
# 20-35 cm from the table, and a 25 s budget per stage. A target that slips behind the fingers or
# the carried object is followed on the Jacobian's prediction for up to 3 s; a target lost anywhere
# else is coasted on the prediction (not held still) for up to 8 frames before the stage gives up.
PANDA_SERVO = UIBVSConfig(
    dt=0.1,
    gain=1.5,
    adaptive_gain=AdaptiveGain(gain_zero=3.0, gain_inf=1.5, slope_zero=0.3),
    max_iterations=250,
    settle_steps=2,
    divergence_steps=15,
    max_lost_frames=8,
    max_reestimations=2,
    max_predicted_frames=30,
    coast_lost=True,
    noise=None,  # NoiseHandling (issue #28) is not measured on the simulator suite: off, as before
)

# Measured frames whose largest target region the sliver rule (TaskRunConfig.min_area_ratio) compares
# with: 0.5 s, over which a real view's region changes by a few tenths at most.
SLIVER_WINDOW = 5


@dataclass(frozen=True)
class TaskRunConfig:
    """How `run_task` servoes and when a stage counts as converged.

    Tolerances are given at `reference_width` (the paper's 336 px camera) and scaled with the image
    width, so a small test camera gets proportionally smaller pixel thresholds (at least 1 px).
    Linear settings are in m (per step / per exploration move), angular ones in rad.
    """

    servo: UIBVSConfig = PANDA_SERVO
    tolerance_px: float = 3.0
    tolerance_sine: float = 0.02
    reference_width: int = 336
    explore_linear: float = 0.01
    explore_angular: float = 0.06
    max_step_linear: float = 0.012
    max_step_angular: float = 0.08
    point_axes: tuple[str, ...] = POINT_AXES
    rotation_axis: str = ROTATION_AXIS
    features: FeatureConfig = FeatureConfig()
    check_holding: bool = True
    fill_occlusion: bool = True  # pixels of the arm / carried object inside the target's hull count as target
    # Keep the target's region to the components near last frame's (see `geometry.gating`): a
    # segmenter's stray blobs elsewhere neither pull the features nor stand in for a hidden target.
    # None: the whole above-threshold map, as in the paper.
    gate: GateConfig | None = GateConfig()
    # Place stage: when the segmenter finds no carried object on the first frame (an object held close
    # to the camera looks unlike the same object on the table), take the gripper's heuristic features
    # for it: the object sits between the fingers. False: wait for a frame where it is found.
    carried_fallback: bool = True
    # A par error needs a line; a region this round (major/minor eigenvalue ratio) has no reliable
    # direction (its PCA axis turns with every change of view), so its par rows count as satisfied.
    min_par_elongation: float = 1.5
    # The par error sin(theta) of two undirected lines has no slope at 90 deg and flips sign there
    # from frame to frame (a pen lying across the fingers never turns); servo the angle theta instead,
    # continued across +-90 deg from the previous frame. Near the goal theta ~ sin(theta).
    par_as_angle: bool = True
    # Place stage: when the target vanishes behind the carried object (last seen touching it, less
    # than the carried object's radius away), the two are aligned along the camera ray.
    hidden_counts_as_aligned: bool = True
    # A target lost while every pixel error was within this many px (at `reference_width`) of its goal
    # is taken as hidden too: the camera is then right over it, where the fingers cover it and a
    # segmenter, seeing it close up and cut by the image border, may drop it for a few frames. The
    # servo goes on on the Jacobian's prediction (up to `servo.max_predicted_frames`), which near the
    # goal is accurate. None: only a target last seen touching the arm or carried object counts as hidden.
    lost_near_goal_px: float | None = 20.0
    # A target region smaller than this fraction of the largest of the last few measured ones
    # (SLIVER_WINDOW) is taken as lost for that frame: frames are 0.1 s apart, so a region that halved
    # within a few is a sliver the segmenter half found (a closet handle between the fingers: 558 px,
    # then 246 px with the line's error 5 -> 50 px, then gone), and its error would replace the
    # near-goal one the servo predicts from over the lost frames. Object-gripper stages only: in the
    # place stage the carried object covers half the container from one exploratory move to the next,
    # and dropping those views left the Jacobian unexplored (2 of the 12 rows failed so at seed 0).
    # None: every region counts.
    min_area_ratio: float | None = 0.5
    # With `fill_occlusion`: also fill the hidden part of an ellipse fitted to the target's visible
    # outline (a container's rim, see `geometry.amodal`); None: the convex hull only.
    amodal: AmodalConfig | None = AmodalConfig()

    def __post_init__(self) -> None:
        for name in ("tolerance_px", "tolerance_sine", "explore_linear", "explore_angular", "max_step_linear",
                     "max_step_angular"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TaskRunConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.reference_width < 1:
            raise ValueError("reference_width must be >= 1")
        if self.lost_near_goal_px is not None and not self.lost_near_goal_px > 0:
            raise ValueError(f"TaskRunConfig.lost_near_goal_px must be > 0 or None, got {self.lost_near_goal_px}")
        if self.min_area_ratio is not None and not 0.0 < self.min_area_ratio < 1.0:
            raise ValueError(f"TaskRunConfig.min_area_ratio must be in (0, 1) or None, got {self.min_area_ratio}")

    def pixel_tolerance(self, width: int) -> float:
        return max(1.0, self.tolerance_px * width / self.reference_width)

    def near_goal_radius(self, width: int) -> float | None:
        """`lost_near_goal_px` at an image `width` px wide (None when off)."""
        if self.lost_near_goal_px is None:
            return None
        return self.lost_near_goal_px * width / self.reference_width

    def servo_for(self, axes: Sequence[str], control_space: str) -> UIBVSConfig:
        """The UIBVS settings for one stage's axes (per-axis exploration and step sizes)."""
        if control_space != "cartesian":
            return self.servo
        explore = [self.explore_angular if a.startswith("w") else self.explore_linear for a in axes]
        step = [self.max_step_angular if a.startswith("w") else self.max_step_linear for a in axes]
        return dataclasses.replace(self.servo, explore_step=explore, max_step=step)


@dataclass
class StepEvent:
    """What one control iteration saw, for videos and progress bars.

    `maps`: saliency (H, W) float32 per feature source ("target", "carried") of this frame;
    `features`: the interaction's features by source; `error`: the stacked error (None when lost).
    """

    stage: str
    record: StepRecord
    image: np.ndarray
    maps: dict[str, np.ndarray]
    features: dict[str, SaliencyFeatures]
    error: StackedError | None
    constraints: list[ConstraintSpec]


OnStep = Callable[[StepEvent], None]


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


def _grasp_prompt(plan: Plan) -> str:
    return plan.prompts.carried or plan.prompts.target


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


class _Stage:
    """One servo stage: perception -> interaction errors -> UIBVS, with the frame state for on_step."""

    def __init__(self, name: str, env: TaskEnvironment, perception: Perception,
                 interaction: ObjectGripperInteraction | ObjectObjectInteraction, prompts: dict[str, str],
                 on_step: OnStep | None, fill_occlusion: bool = True, gate: GateConfig | None = None) -> None:
        self.name, self.env, self.perception, self.interaction = name, env, perception, interaction
        self.prompts = prompts  # source -> phrase ("target", and "carried" in object-object)
        self.on_step = on_step
        self.fill_occlusion = fill_occlusion
        self.gate = gate
        self._gated: np.ndarray | None = None  # the target's last non-empty gated region
        self.carried_fallback = False
        self.carried_fallback_used = False
        self.threshold = interaction.feature_config.threshold
        self.carried_mask: np.ndarray | None = None  # static in the eye-in-hand view, kept from frame 1
        self.self_mask: np.ndarray | None = None  # the arm's own pixels, static too
        self.min_par_elongation = 0.0
        self.hidden_counts_as_aligned = False
        self.hidden_frames = 0  # frames where the target was hidden behind the carried object
        self.last_image: np.ndarray | None = None
        self.last_maps: dict[str, np.ndarray] = {}
        self.last_error: StackedError | None = None
        self._last_measured: StackedError | None = None  # the latest error measured (kept over lost frames)
        self.near_goal_px: float | None = None  # see TaskRunConfig.lost_near_goal_px (at this camera's width)
        self.amodal: AmodalConfig | None = None  # see TaskRunConfig.amodal
        self.min_area_ratio: float | None = None  # see TaskRunConfig.min_area_ratio
        self._last_target_mask: np.ndarray | None = None
        self._areas: deque[int] = deque(maxlen=SLIVER_WINDOW)  # the target's last measured areas (px)
        self.par_as_angle = False
        self._par_prev: dict[int, float] = {}

    def _par_angles(self, err: StackedError) -> StackedError:
        """Par rows as angles (rad), unwrapped against the previous frame."""
        vector = err.vector.copy()
        changed = False
        for spec, sl in err.parts:
            if spec.kind != "par":
                continue
            i = sl.start
            theta = float(np.arcsin(np.clip(vector[i], -1.0, 1.0)))
            prev = self._par_prev.get(i)
            # Continue across the +-90 deg seam only (lines within 30 deg of perpendicular on both
            # frames); elsewhere theta stays in [-90, 90] deg so that it never winds up.
            if prev is not None and abs(prev) > np.pi / 3 and abs(theta) > np.pi / 3 and prev * theta < 0:
                theta += np.pi if prev > theta else -np.pi
            theta = float(np.clip(theta, -2 * np.pi / 3, 2 * np.pi / 3))
            self._par_prev[i] = theta
            vector[i] = theta
            changed = True
        if not changed:
            return err
        return StackedError(vector=vector, parts=err.parts, units=err.units, labels=err.labels)

    def _round_target_par(self, err: StackedError) -> StackedError:
        """Zero the par rows when the target region is too round to have a direction."""
        target = self.interaction.target
        if target is None or target.lost or not target.elongation < self.min_par_elongation:
            return err
        vector = err.vector.copy()
        for spec, sl in err.parts:
            if spec.kind == "par" and spec.target == "target":
                vector[sl] = 0.0
        return StackedError(vector=vector, parts=err.parts, units=err.units, labels=err.labels)

    def _hidden_behind_carried(self) -> bool:
        """Was the target last seen touching the carried object, within its radius of alignment?"""
        if not self.hidden_counts_as_aligned or self.carried_mask is None or self._last_target_mask is None:
            return False
        if self.last_error is None:
            return False
        if not _touching(self._last_target_mask, [self.carried_mask], 2):
            return False
        radius = float(np.sqrt(self.carried_mask.sum() / np.pi))
        p2p = [self.last_error.vector[sl] for spec, sl in self.last_error.parts if spec.kind == "p2p"]
        return bool(p2p) and float(np.linalg.norm(p2p[0])) <= radius

    def target_occluded(self) -> bool:
        """Was the target last seen touching what stands in front of it (the arm, the carried object),
        or within ``near_goal_px`` of its goal? Then a lost frame means "hidden", and the servo may go
        on on the predicted error."""
        last = self._gated if self._gated is not None else self._last_target_mask
        occluders = [m for m in (self.self_mask, self.carried_mask) if m is not None]
        if last is not None and _touching(last, occluders, 3):
            return True
        return self._lost_near_goal()

    def _lost_near_goal(self) -> bool:
        err = self._last_measured
        if self.near_goal_px is None or err is None:
            return False
        px = np.array([u == "px" for u in err.units])
        return bool(px.any()) and float(np.max(np.abs(err.vector[px]))) <= self.near_goal_px

    def _sliver(self, region: np.ndarray) -> bool:
        """Is the (H, W) bool target `region` under `min_area_ratio` of the largest of the last
        `SLIVER_WINDOW` measured ones? (Not just the last one: a region may fall apart over two frames,
        558 -> 300 -> 160 px, each above half the one before.)"""
        if self.min_area_ratio is None or not self._areas:
            return False
        return float(region.sum()) < self.min_area_ratio * max(self._areas)

    def _gate_target(self) -> None:
        """Clear the target map outside its gated region. What lies in front of the target (the arm,
        the carried object) cannot be target, so it is cleared first: a segmenter that spills onto
        them would otherwise bridge the gate to the hand."""
        target = self.last_maps["target"]
        for mask in (self.self_mask, self.carried_mask):
            if mask is not None:
                target = np.where(mask, 0.0, target)
        assert self.gate is not None  # measure() gates only when a gate is configured
        gated, region = gate_region(target, self.threshold, self._gated, self.gate)
        if region.any():
            self._gated = region
        self.last_maps["target"] = gated

    def measure(self) -> np.ndarray | None:
        image = self.env.camera_image()
        inter = self.interaction
        need_carried = isinstance(inter, ObjectObjectInteraction) and inter.carried is None
        sources = ["target"] + (["carried"] if need_carried else [])
        maps = self.perception.saliency(image, [self.prompts[s] for s in sources])
        self.last_image = image
        self.last_maps = {s: maps[k] for k, s in enumerate(sources)}
        if self.fill_occlusion and self.self_mask is None:
            self_mask = getattr(self.env, "self_mask", None)
            if self_mask is not None:
                self.self_mask = np.asarray(self_mask(), dtype=bool)
        if isinstance(inter, ObjectObjectInteraction) and "carried" in self.last_maps:
            if self.gate is not None:
                self.last_maps["carried"] = gate_region(self.last_maps["carried"], self.threshold, None, self.gate)[0]
            self.carried_mask = self.last_maps["carried"] >= self.threshold
            if self.carried_fallback and not self.carried_mask.any():
                h, w = self.carried_mask.shape
                inter.set_carried(gripper_features(w, h))
                self.carried_fallback_used = True
                self.carried_mask = None
        if self.gate is not None:
            self._gate_target()
        if self.fill_occlusion:
            occluder = self.self_mask
            if self.carried_mask is not None:
                occluder = self.carried_mask if occluder is None else (occluder | self.carried_mask)
            if occluder is not None:
                self.last_maps["target"] = fill_occluded(self.last_maps["target"], occluder, self.threshold,
                                                         self.amodal)
        if isinstance(inter, ObjectObjectInteraction):
            err = inter.errors(self.last_maps["target"], self.last_maps.get("carried"))
        else:
            err = inter.errors(self.last_maps["target"])
        region = self.last_maps["target"] >= self.threshold
        if err is not None and not isinstance(inter, ObjectObjectInteraction) and self._sliver(region):
            err = None
        if err is not None:
            err = self._round_target_par(err)
            if self.par_as_angle:
                err = self._par_angles(err)
            self._last_target_mask = region
            self._areas.append(int(region.sum()))
            self.hidden_frames = 0
            self.last_error = self._last_measured = err
            return err.vector
        if isinstance(inter, ObjectObjectInteraction) and self._hidden_behind_carried():
            # Aligned along the camera ray: report zero error (the stage converges, the primitive
            # lowers the object onto what lies behind it). The last measured error stays on record.
            self.hidden_frames += 1
            return np.zeros(inter.dim)
        self.last_error = None
        return None

    def step(self, record: StepRecord) -> None:
        if self.on_step is None or self.last_image is None:
            return
        self.on_step(StepEvent(self.name, record, self.last_image, dict(self.last_maps),
                               dict(self.interaction.features), self.last_error,
                               list(self.interaction.specs)))


def _touching(region: np.ndarray, occluders: Sequence[np.ndarray], gap_px: int) -> bool:
    """Does the (H, W) bool `region` come within `gap_px` px of any of the (H, W) bool `occluders`?"""
    if not occluders:
        return False
    front = np.logical_or.reduce(list(occluders))
    return bool((pixels_near(front, gap_px) & region).any())


def fill_occluded(target: np.ndarray, occluder: np.ndarray, threshold: float = 0.5,
                  amodal: AmodalConfig | None = None) -> np.ndarray:
    """The target's saliency with the occluder's pixels inside the target's convex hull set to 1, and,
    with `amodal`, inside the ellipse through the target's visible outline (`geometry.amodal`).

    In the place stage the carried object sits in front of the target and, once they are aligned,
    hides the target's middle: the visible rest is a ring or a few slivers whose centroid jumps from
    frame to frame. Counting the hidden part inside the target's outline as target gives the
    centroid of the whole outline instead (amodal completion by the convex hull). When only the far
    rim shows, the hull is the rim itself; the ellipse through it restores the hidden near half.
    `target`: (H, W) float in [0, 1]; `occluder`: (H, W) bool. Returns a new float32 map.
    """
    import cv2

    visible = target >= threshold
    if not visible.any() or not occluder.any():
        return target
    points = cv2.findNonZero(visible.astype(np.uint8))
    hull = cv2.convexHull(points)
    inside = np.zeros(target.shape, np.uint8)
    cv2.fillConvexPoly(inside, hull, 1)
    out = np.array(target, dtype=np.float32, copy=True)
    out[(inside > 0) & occluder] = 1.0
    if amodal is not None:
        ellipse = amodal_ellipse(visible, occluder, amodal)
        if ellipse is not None:
            out[ellipse & occluder] = 1.0
    return out


def _servo(stage: _Stage, robot: Any, axes: tuple[str, ...], config: TaskRunConfig,
           tolerance: np.ndarray) -> ServoResult:
    view = AxisSubsetRobot(robot, axes) if robot.control_space == "cartesian" else robot
    controller = UIBVS(config.servo_for(axes, robot.control_space))
    return controller.run(view, stage.measure, tolerance, on_step=stage.step, occluded=stage.target_occluded)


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
    config: TaskRunConfig = TaskRunConfig(),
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
        config: servo settings and tolerances.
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
            current = "plan"
            try:
                if planner is None:
                    from langservo.planning import RulePlanner

                    planner = RulePlanner()
                plan = planner.plan(str(task), image)
            except Exception as exc:
                raise _AttemptFailed("plan", f"planner error: {type(exc).__name__}: {exc}") from exc
        tol_px = config.pixel_tolerance(size[0])
        robot = env.robot

        # --- stage 1: the gripper onto the object to pick up / the handle ----------------------
        current = "grasp"
        grasp_prompt = _grasp_prompt(plan)
        inter = ObjectGripperInteraction(plan.grasp_constraints, size, features=config.features)
        axes = stage_axes(plan.grasp_constraints, robot, config.point_axes, config.rotation_axis)
        tol = tolerances_for(plan.grasp_constraints, px=tol_px, sine=config.tolerance_sine)
        stage = StageResult("grasp", {"target": grasp_prompt}, list(plan.grasp_constraints), axes, tol)
        stages.append(stage)
        _run_stage(stage, env, perception, inter, on_step, config, on_stage,
                   primitive=env.pull if plan.context == "pull-open" else env.grasp,
                   source=lambda: inter.gripper, target=lambda: inter.target)
        if plan.interaction != "object-object":
            return _finish(plan, stages, env, t0)
        if config.check_holding and not env.holding():
            raise _AttemptFailed("grasp", "grasp slip: nothing is held after the grasp")

        # --- stage 2: the carried object onto the target -------------------------------------
        name = "pour" if plan.context == "grasp-and-pour" else "place"
        current = name
        moved = env.view_place_target()
        if not moved.ok:
            raise _AttemptFailed(name, f"{name} stage: {moved.reason}")
        image = env.camera_image()
        size = _image_size(image)
        inter2 = ObjectObjectInteraction(plan.place_constraints, size, features=config.features)
        axes = stage_axes(plan.place_constraints, robot, config.point_axes, config.rotation_axis)
        tol = tolerances_for(plan.place_constraints, px=config.pixel_tolerance(size[0]), sine=config.tolerance_sine)
        prompts = {"target": plan.prompts.target, "carried": plan.prompts.carried or ""}
        stage2 = StageResult(name, prompts, list(plan.place_constraints), axes, tol)
        stages.append(stage2)

        def before_primitive() -> None:
            if config.check_holding and not env.holding():
                raise _AttemptFailed(name, f"grasp slip: the carried object was lost during the {name} stage")

        _run_stage(stage2, env, perception, inter2, on_step, config, on_stage,
                   primitive=env.pour if name == "pour" else env.place,
                   source=lambda: inter2.carried, target=lambda: inter2.target, before_primitive=before_primitive)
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


def _run_stage(stage: StageResult, env: TaskEnvironment, perception: Perception,
               inter: ObjectGripperInteraction | ObjectObjectInteraction, on_step: OnStep | None,
               config: TaskRunConfig, on_stage: Callable[[StageResult], None] | None,
               primitive: Callable[[tuple[float, float] | None], PrimitiveOutcome],
               source: Callable[[], SaliencyFeatures | None], target: Callable[[], SaliencyFeatures | None],
               before_primitive: Callable[[], None] | None = None) -> None:
    """Servo one stage and run its primitive; raises `_AttemptFailed` when either fails."""
    t0 = time.perf_counter()
    # A new stage starts from a new view: trackers re-annotate, as a user of the classical
    # interface would mark the new target.
    perception.reset()
    runner = _Stage(stage.name, env, perception, inter, stage.prompts, on_step, config.fill_occlusion, config.gate)
    runner.min_par_elongation = config.min_par_elongation
    runner.par_as_angle = config.par_as_angle
    runner.hidden_counts_as_aligned = config.hidden_counts_as_aligned
    runner.carried_fallback = config.carried_fallback
    if inter.image_size is not None:
        runner.near_goal_px = config.near_goal_radius(inter.image_size[0])
    runner.amodal = config.amodal
    runner.min_area_ratio = config.min_area_ratio
    try:
        stage.servo = _servo(runner, env.robot, stage.axes, config, stage.tolerance)
        notes = []
        if runner.carried_fallback_used:
            notes.append("the carried object was not segmented: the gripper's point stood in for it")
        if runner.hidden_frames:
            notes.append("the target ended hidden behind the carried object (taken as aligned)")
        if stage.servo.predicted_frames:
            notes.append(f"the target was hidden for {stage.servo.predicted_frames} frames "
                         "(servoed on the Jacobian's prediction)")
        stage.note = "; ".join(notes)
        if not stage.servo.converged:
            raise _AttemptFailed(stage.name, f"{stage.name} stage: servo {stage.servo.reason} after "
                                             f"{stage.servo.iterations} iterations")
        if before_primitive is not None:
            before_primitive()
        stage.pixel = aligned_pixel(stage.constraints, source(), target())
        stage.primitive = primitive(stage.pixel)
        if not stage.primitive.ok:
            raise _AttemptFailed(stage.name, f"{stage.name} stage: {stage.primitive.reason}")
    finally:
        stage.duration_s = time.perf_counter() - t0
        stage_log = getattr(perception, "stage_log", None)  # e.g. the background front-end's model latencies
        if callable(stage_log):
            stage.perception = stage_log()
        if on_stage is not None:
            on_stage(stage)


def _finish(plan: Plan, stages: list[StageResult], env: TaskEnvironment, t0: float) -> TaskResult:
    ok, why = env.check()
    return TaskResult(bool(ok), why, plan, stages, time.perf_counter() - t0, None if ok else "check")
