"""Task environments: what the task runner needs from a world besides the servo `Robot`.

A `TaskEnvironment` is the robot (`langservo.robot.Robot`, all the servo loop talks to) plus the
finishing motion primitives and the task's success check. The simulator implements it here
(`SimTaskEnvironment`); a real-arm driver implements the same few methods (its primitives are
the arm's scripted motions; its success check may ask the operator).

Rule kept by the runner: the servoing stage only sees camera images through `camera_image()`
and moves through `robot`; ground-truth poses are for the primitives and the success check only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from langservo.outcome import PrimitiveOutcome
from langservo.pixels import REFERENCE_WIDTH
from langservo.robot import Robot

if TYPE_CHECKING:
    from langservo.sim import SimConfig, SimWorld
    from langservo.sim.tasks import TaskScene

Pixel = tuple[float, float]


@runtime_checkable
class TaskEnvironment(Protocol):
    """A world the task runner can act in.

    Pixels passed to primitives are image coordinates (u, v) in the current camera image where the
    servo stage aligned things (None: the gripper's heuristic point (W/2, 4H/5)); a primitive turns
    that image alignment into a 3-D motion.

    Optional (`SelfMasking`): `self_mask() -> (H, W) bool` of the robot's own gripper/hand pixels in the
    last image (static in an eye-in-hand view; a real arm can use a calibration image). The runner then
    counts target pixels hidden behind the fingers inside the target's outline as target (see
    `geometry.amodal.fill_occluded`).

    Optional (`KnowsImageUp`): `image_up() -> (u, v) | None`, the world's up direction projected into the current camera
    image (u right, v down; its length is the sine of the optical axis' angle from the vertical), from the
    arm's joint angles and the camera's mounting rotation. Model perception then turns each frame the right
    way up by quarter turns before segmenting it (`langservo.perception.upright`).
    """

    @property
    def robot(self) -> Robot:
        """The arm the servo controller drives."""
        ...

    def camera_image(self) -> np.ndarray:
        """A fresh eye-in-hand RGB frame, (H, W, 3) uint8 (what perception sees)."""
        ...

    def grasp(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        """Descend onto what is seen at `pixel`, close the gripper and lift."""
        ...

    def pull(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        """Grasp the handle seen at `pixel` and pull the door/drawer open."""
        ...

    def view_place_target(self) -> PrimitiveOutcome:
        """Holding the carried object, move to the viewing pose of the place/pour stage."""
        ...

    def place(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        """Lower the held object onto the container seen at `pixel` and release it."""
        ...

    def pour(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        """Tilt the held vessel over the target seen at `pixel`."""
        ...

    def holding(self) -> bool:
        """Whether the gripper holds something (grasp-slip detection)."""
        ...

    def check(self) -> tuple[bool, str]:
        """(success, why) of the task in the current state."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-ready facts about the episode (start view, start pose) for logs."""
        ...


@runtime_checkable
class SelfMasking(Protocol):
    """An environment that knows its robot's own pixels (optional beside `TaskEnvironment`)."""

    def self_mask(self) -> np.ndarray:
        """(H, W) bool pixels of the gripper/hand in the last image (static in an eye-in-hand view)."""
        ...


@runtime_checkable
class KnowsImageUp(Protocol):
    """An environment that knows the world's up direction in its camera image (optional)."""

    def image_up(self) -> tuple[float, float] | None:
        """The world's up projected into the current image (u right, v down), from the arm's kinematics."""
        ...


@dataclass
class SimTaskEnvironment:
    """`TaskEnvironment` over a `SimWorld` and one suite row's `TaskScene`.

    It keeps the last rendered observation so that ground-truth masks (oracle perception, the
    classical interface's first-frame annotation) are those of the very frame perception got.
    """

    world: "SimWorld"
    scene: "TaskScene"
    rng: np.random.Generator
    _obs: Any = field(default=None, init=False, repr=False)
    _start: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        robot = self.world.robot
        cam = robot.camera_pose()
        self._start = {
            "task": self.scene.task.id,
            "view": self.scene.view,
            "start_view_ok": bool(self.scene.start_view_ok),
            "start_joints": [round(float(q), 5) for q in robot.joint_positions()],
            "start_camera_position": [round(float(x), 5) for x in cam.t],
            "start_camera_rotation": [[round(float(x), 5) for x in r] for r in cam.R],
            "objects": [o.name for o in self.world.objects],
        }

    # --- construction ---------------------------------------------------------------------------
    @classmethod
    def reset(cls, world: "SimWorld", task_id: str, seed: int | np.random.Generator,
              view: str | None = None, distractors: int | tuple[int, int] = (0, 2)) -> "SimTaskEnvironment":
        """Build the scene of suite row `task_id` in `world` with a random start pose from `seed`."""
        from langservo.sim.tasks import reset_task  # the sim (pybullet) loads on first use, not with this module

        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        return cls(world, reset_task(world, task_id, rng, view=view, distractors=distractors), rng)

    # --- TaskEnvironment ------------------------------------------------------------------------
    @property
    def robot(self) -> Robot:
        return self.world.robot

    def camera_image(self) -> np.ndarray:
        self._obs = self.world.observe()
        return self._obs.rgb

    def grasp(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        return self.scene.grasp(pixel)

    def pull(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        return self.scene.pull(pixel)

    def view_place_target(self) -> PrimitiveOutcome:
        ok = self.scene.view_place_target(self.rng)
        return PrimitiveOutcome("view_place_target", bool(ok),
                                "moved to a top-down view of the place target" if ok
                                else "no viewing pose that sees the place target")

    def place(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        return self.scene.place(pixel)

    def pour(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        return self.scene.pour(pixel)

    def holding(self) -> bool:
        return self.world.robot.holding() is not None

    def check(self) -> tuple[bool, str]:
        ok, why = self.scene.check()
        return bool(ok), why

    def describe(self) -> dict[str, Any]:
        return dict(self._start)

    def sim_time(self) -> float:
        """The simulator's clock (s): what a simulated segmenter latency is counted in."""
        return self.world.sim_time

    def wait(self, seconds: float) -> None:
        """Let `seconds` of simulated time pass with the arm holding still (a camera waiting for its segmenter)."""
        self.world.robot.stop()
        self.world.step_time(max(0.0, float(seconds)))

    def image_up(self) -> tuple[float, float]:
        """The world's +z in image coordinates (u right, v down) from the camera's pose: the robot's
        kinematics, not an object pose."""
        R = self.world.robot.camera_pose().R  # camera (OpenCV axes) in the world: row 2 = world z in camera axes
        return float(R[2, 0]), float(R[2, 1])

    def self_mask(self) -> np.ndarray:
        """(H, W) bool pixels of the arm itself (fingers, hand) in the last frame: the robot's
        self-model, not an object pose."""
        if self._obs is None:
            self.camera_image()
        seg = self._obs.seg
        return (seg >= 0) & ((seg & 0xFFFFFF) == self.world.robot.body)

    # --- ground truth for oracle / classical perception -------------------------------------------
    def mask(self, phrase: str) -> np.ndarray:
        """Ground-truth (H, W) bool mask of `phrase` in the last frame `camera_image` returned."""
        if self._obs is None:
            self.camera_image()
        return self.world.mask_for(phrase, self._obs)


def make_sim_world(image_size: int = REFERENCE_WIDTH, seed: int = 0, config: "SimConfig | None" = None) -> "SimWorld":
    """A `SimWorld` with the camera at `image_size` px (pybullet imported here, not at module import)."""
    from langservo.sim import SimConfig, SimWorld

    return SimWorld(config or SimConfig(image_size=image_size, seed=seed))


def environment_facts(env: TaskEnvironment) -> Mapping[str, Any]:
    """`env.describe()`, tolerant of drivers that fail to describe themselves."""
    try:
        return dict(env.describe())
    except Exception as exc:  # a log entry must never end an attempt
        return {"describe_error": f"{type(exc).__name__}: {exc}"}
