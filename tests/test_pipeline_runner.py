"""run_task on a fake planar world (fast) and on the simulator (e2e), and the runner's helpers."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pytest

from langservo.geometry import ConstraintSpec, saliency_features
from langservo.pipeline.axes import AxisSubsetRobot, stage_axes
from langservo.pipeline.environment import PrimitiveOutcome, TaskEnvironment
from langservo.pipeline.filters import SliverConfig
from langservo.pipeline.runner import TaskRunConfig, aligned_pixel, run_task
from langservo.planning import Plan

SIZE = 96


# --- a fake world: a disc on a plane seen by a camera that translates ------------------------
class PlanarRobot:
    """Cartesian robot over (vx, vy, vz, wz); the camera image shifts by -px_per_m * (x, y)."""

    control_space = "cartesian"
    axis_names = ("vx", "vy", "vz", "wz")
    dof = 4

    def __init__(self) -> None:
        self.q = np.zeros(4)
        self.commands: list[np.ndarray] = []

    def positions(self) -> np.ndarray:
        return self.q.copy()

    def velocity_limits(self) -> np.ndarray:
        return np.array([0.1, 0.1, 0.1, 0.6])

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        v = np.asarray(velocity, float)
        assert v.shape == (4,)
        assert np.all(np.abs(v) <= self.velocity_limits() + 1e-9), v  # limits always hold
        self.commands.append(v.copy())
        self.q = self.q + v * duration

    def stop(self) -> None:
        pass

    def camera_image(self) -> np.ndarray:
        return np.zeros((SIZE, SIZE, 3), np.uint8)

    def open_gripper(self) -> None:
        pass

    def close_gripper(self) -> None:
        pass


@dataclass
class PlanarEnv:
    """TaskEnvironment with two discs (an object to pick, a container) on a plane."""

    objects: dict[str, tuple[float, float]] = field(default_factory=lambda: {"the lemon": (30.0, 25.0),
                                                                            "the bowl": (70.0, 40.0)})
    px_per_m: float = 400.0
    holds_after_grasp: bool = True
    calls: list[str] = field(default_factory=list)
    _robot: PlanarRobot = field(default_factory=PlanarRobot)
    _holding: bool = False

    @property
    def robot(self) -> PlanarRobot:
        return self._robot

    def camera_image(self) -> np.ndarray:
        return np.zeros((SIZE, SIZE, 3), np.uint8)

    def mask(self, phrase: str) -> np.ndarray:
        vv, uu = np.mgrid[0:SIZE, 0:SIZE]
        if phrase not in self.objects:
            return np.zeros((SIZE, SIZE), bool)
        if self._holding and phrase == "the lemon":
            u, v = SIZE / 2, 0.8 * SIZE  # carried: static at the gripper point
        else:
            u0, v0 = self.objects[phrase]
            u, v = u0 - self.px_per_m * self._robot.q[0], v0 - self.px_per_m * self._robot.q[1]
        return (uu - u) ** 2 + (vv - v) ** 2 <= 36

    def grasp(self, pixel=None) -> PrimitiveOutcome:
        self.calls.append(f"grasp {pixel}")
        self._holding = self.holds_after_grasp
        return PrimitiveOutcome("grasp", True, "closed")

    def pull(self, pixel=None) -> PrimitiveOutcome:
        self.calls.append("pull")
        return PrimitiveOutcome("pull", True, "pulled")

    def view_place_target(self) -> PrimitiveOutcome:
        self.calls.append("view")
        return PrimitiveOutcome("view_place_target", True, "viewing")

    def place(self, pixel=None) -> PrimitiveOutcome:
        self.calls.append(f"place {pixel}")
        self._holding = False
        return PrimitiveOutcome("place", True, "released")

    def pour(self, pixel=None) -> PrimitiveOutcome:
        return PrimitiveOutcome("pour", True, "poured")

    def holding(self) -> bool:
        return self._holding

    def check(self) -> tuple[bool, str]:
        return "place" in " ".join(self.calls) or self.calls[-1].startswith("grasp"), "checked"

    def describe(self) -> dict:
        return {"fake": True}


class MaskPerception:
    name = "fake-oracle"

    def __init__(self, env: PlanarEnv, blind: bool = False, fail: bool = False) -> None:
        self.env, self.blind, self.fail, self.resets = env, blind, fail, 0

    def reset(self) -> None:
        self.resets += 1

    def saliency(self, image, prompts):
        if self.fail:
            raise RuntimeError("camera unplugged")
        if self.blind:
            return np.zeros((len(prompts), SIZE, SIZE), np.float32)
        return np.stack([self.env.mask(p) for p in prompts]).astype(np.float32)


FAST = TaskRunConfig(tolerance_px=1.0, reference_width=SIZE)


def test_fake_env_is_a_task_environment():
    assert isinstance(PlanarEnv(), TaskEnvironment)


def test_pick_and_place_runs_both_stages_on_a_fake_world():
    env = PlanarEnv()
    perception = MaskPerception(env)
    events = []
    result = run_task("put the lemon in the bowl", env, perception, config=FAST, on_step=events.append)
    assert result.success, result.reason
    assert [s.name for s in result.stages] == ["grasp", "place"]
    assert all(s.servo is not None and s.servo.converged for s in result.stages)
    assert result.stages[0].axes == ("vx", "vy")  # p2p: translations across the optical axis only
    assert env.calls[0].startswith("grasp") and env.calls[1] == "view" and env.calls[2].startswith("place")
    assert perception.resets == 2  # a fresh annotation per stage
    assert {e.stage for e in events} == {"grasp", "place"}
    # The lemon is segmented on the place stage's first frame (the Jacobian estimate's, no step): every
    # place step still carries its region, for a primitive that reads the depths under it.
    place = [e for e in events if e.stage == "place"]
    assert all("carried" not in e.maps and e.carried is not None for e in place)
    assert all(np.array_equal(e.carried, place[0].carried) for e in place) and place[0].carried.sum() > 10
    assert all(e.carried is None for e in events if e.stage == "grasp")
    assert result.history and len(result.history) == sum(s.iterations for s in result.stages)
    # the robot's unservoed axes were never commanded
    assert all(c[2] == 0 and c[3] == 0 for c in env.robot.commands)
    d = result.to_dict()
    assert d["iterations"] == {"grasp": result.stages[0].iterations, "place": result.stages[1].iterations}


class CarriedBlindPerception(MaskPerception):
    """Finds the bowl, never the lemon once it is in the hand; adds a stray blob far from the bowl."""

    def saliency(self, image, prompts):
        maps = []
        for p in prompts:
            m = self.env.mask(p).astype(np.float32)
            if p == "the lemon" and self.env._holding:
                m[:] = 0.0
            if p == "the bowl":
                m[2:8, 2:8] = 1.0  # a stray blob in the corner (the gate drops it)
            maps.append(m)
        return np.stack(maps)


def test_place_stage_falls_back_to_the_gripper_point_and_gates_a_stray_blob():
    env = PlanarEnv()
    result = run_task("put the lemon in the bowl", env, CarriedBlindPerception(env), config=FAST)
    assert result.success, result.reason
    place = result.stages[1]
    assert "gripper's point stood in" in place.note
    bowl = np.array(env.objects["the bowl"]) - env.px_per_m * env.robot.q[:2]
    assert np.linalg.norm(bowl - np.array([SIZE / 2, 0.8 * SIZE])) < 2.0  # the bowl under the gripper point
    # without the gate the static blob holds part of the centroid still: no progress, "stalled"
    env2 = PlanarEnv()
    ungated = run_task("put the lemon in the bowl", env2, CarriedBlindPerception(env2),
                       config=dataclasses.replace(FAST, gate=None))
    assert not ungated.success and "stalled" in ungated.reason
    # without the fallback the place stage never sees the carried object
    env3 = PlanarEnv()
    blind = run_task("put the lemon in the bowl", env3, CarriedBlindPerception(env3),
                     config=dataclasses.replace(FAST, carried_fallback=False))
    assert not blind.success and blind.failed_stage == "place" and "target_lost" in blind.reason


def test_lost_target_is_recorded_not_raised():
    env = PlanarEnv()
    result = run_task("grasp the lemon", env, MaskPerception(env, blind=True), config=FAST)
    assert not result.success
    assert result.failed_stage == "grasp" and "target_lost" in result.reason
    assert result.stages[0].primitive is None  # no primitive after a failed servo


class NearBlindPerception(MaskPerception):
    """Drops the target once its centre comes within `radius` px of the gripper point, as a segmenter
    may for an object seen close up under the fingers."""

    def __init__(self, env: PlanarEnv, radius: float) -> None:
        super().__init__(env)
        self.radius = radius

    def saliency(self, image, prompts):
        maps = super().saliency(image, prompts)
        for m in maps:
            vv, uu = np.nonzero(m)
            if len(uu) and np.hypot(uu.mean() - SIZE / 2, vv.mean() - 0.8 * SIZE) <= self.radius:
                self.hide(m, vv)
        return maps

    def hide(self, m: np.ndarray, vv: np.ndarray) -> None:
        """Blank the map `m` (in place) of a target near the gripper point; `vv`: its pixels' rows."""
        m[:] = 0.0


def test_a_target_lost_near_its_goal_is_followed_on_the_prediction():
    env = PlanarEnv()
    result = run_task("grasp the lemon", env, NearBlindPerception(env, radius=8.0), config=FAST)
    assert result.success, result.reason
    grasp = result.stages[0]
    assert grasp.servo.predicted_frames > 0 and "hidden for" in grasp.note
    lemon = np.array(env.objects["the lemon"]) - env.px_per_m * env.robot.q[:2]
    assert np.linalg.norm(lemon - np.array([SIZE / 2, 0.8 * SIZE])) < 2.0  # the prediction was right
    # off: the same view is lost, and holding still never brings it back
    env2 = PlanarEnv()
    off = run_task("grasp the lemon", env2, NearBlindPerception(env2, radius=8.0),
                   config=dataclasses.replace(FAST, lost_near_goal_px=None))
    assert not off.success and "target_lost" in off.reason
    # lost far from the goal (radius larger than the near-goal radius): not predicted
    env3 = PlanarEnv()
    far = run_task("grasp the lemon", env3, NearBlindPerception(env3, radius=30.0),
                   config=dataclasses.replace(FAST, lost_near_goal_px=10.0))
    assert not far.success and "target_lost" in far.reason
    with pytest.raises(ValueError, match="lost_near_goal_px"):
        TaskRunConfig(lost_near_goal_px=0.0)


class SliverPerception(NearBlindPerception):
    """Within `radius` px of the gripper point the target shows as a sliver: its top rows only (about
    a tenth of the disc, centroid ~5 px above the centre), as a segmenter half-finding an object
    between the fingers."""

    def hide(self, m: np.ndarray, vv: np.ndarray) -> None:
        m[vv.min() + 2:] = 0.0


def test_a_sliver_of_the_target_counts_as_lost():
    def final_offset(config: TaskRunConfig) -> tuple[bool, float]:
        env = PlanarEnv()
        result = run_task("grasp the lemon", env, SliverPerception(env, radius=8.0), config=config)
        lemon = np.array(env.objects["the lemon"]) - env.px_per_m * env.robot.q[:2]
        return result.success, float(np.linalg.norm(lemon - np.array([SIZE / 2, 0.8 * SIZE])))

    ok, offset = final_offset(FAST)
    assert ok and offset < 2.0  # servoed on the prediction over the sliver frames
    ok, offset = final_offset(dataclasses.replace(FAST, sliver=None))
    assert offset > 3.0  # chased the sliver's centroid
    with pytest.raises(ValueError, match="min_area_ratio"):
        SliverConfig(min_area_ratio=1.0)


def test_grasp_slip_is_a_failure():
    env = PlanarEnv(holds_after_grasp=False)
    result = run_task("put the lemon in the bowl", env, MaskPerception(env), config=FAST)
    assert not result.success and "grasp slip" in result.reason and result.failed_stage == "grasp"


def test_exceptions_inside_an_attempt_are_recorded():
    env = PlanarEnv()
    result = run_task("grasp the lemon", env, MaskPerception(env, fail=True), config=FAST)
    assert not result.success and "camera unplugged" in result.reason and result.traceback


def test_planner_errors_are_recorded():
    env = PlanarEnv()
    result = run_task("dance a little jig", env, MaskPerception(env), config=FAST)
    assert not result.success and result.failed_stage == "plan" and result.reason.startswith("planner error")


def test_a_ready_plan_skips_the_planner():
    env = PlanarEnv()
    plan = Plan.from_dict({"context": "reach-and-grasp", "prompts": {"target": "the lemon"},
                           "grasp_constraints": ["p2p"]})
    result = run_task(plan, env, MaskPerception(env), planner=object(), config=FAST)
    assert result.success and result.plan is plan


# --- helpers ---------------------------------------------------------------------------------
def test_stage_axes():
    robot = PlanarRobot()
    assert stage_axes([ConstraintSpec("p2p")], robot) == ("vx", "vy")
    assert stage_axes([ConstraintSpec("p2p"), ConstraintSpec("par")], robot) == ("vx", "vy", "wz")
    assert stage_axes([ConstraintSpec("l2l")], robot) == ("vx", "vy", "wz")
    with pytest.raises(ValueError, match="no Cartesian axes"):
        stage_axes([ConstraintSpec("p2p")], robot, point_axes=("vx", "wy"))


def test_axis_subset_robot_pads_and_selects():
    robot = PlanarRobot()
    view = AxisSubsetRobot(robot, ("vx", "wz"))
    assert view.dof == 2 and view.axis_names == ("vx", "wz")
    view.command_velocity(np.array([0.05, 0.2]), 1.0)
    assert np.allclose(robot.q, [0.05, 0, 0, 0.2]) and np.allclose(view.positions(), [0.05, 0.2])
    assert np.allclose(view.velocity_limits(), [0.1, 0.6])
    with pytest.raises(ValueError, match="subset"):
        AxisSubsetRobot(robot, ("vx", "wx"))


def test_aligned_pixel_uses_the_point_or_its_foot_on_the_line():
    vv, uu = np.mgrid[0:64, 0:64]
    bar = ((np.abs(uu - 40) <= 1) & (vv >= 10) & (vv <= 50)).astype(np.float32)  # vertical bar at u = 40
    target = saliency_features(bar)
    gripper = saliency_features(((uu - 32) ** 2 + (vv - 51) ** 2 <= 4).astype(np.float32))
    assert aligned_pixel([ConstraintSpec("p2p")], gripper, target) == pytest.approx(tuple(gripper.point))
    u, v = aligned_pixel([ConstraintSpec("p2l")], gripper, target)
    assert u == pytest.approx(40, abs=0.5) and v <= 51  # on the bar, clamped to its extent


# --- the simulator, oracle perception: one task per context -------------------------------------
@pytest.mark.e2e
@pytest.mark.parametrize("task_id,seed", [("rg01", 0), ("pp02", 0), ("po03", 0), ("gp01", 3)])
def test_oracle_run_reaches_success_per_context(task_id, seed):
    pytest.importorskip("pybullet")
    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world
    from langservo.pipeline.perception_setup import PerceptionFactory
    from langservo.tasktable import get_task

    world = make_sim_world(144)
    try:
        env = SimTaskEnvironment.reset(world, task_id, seed)
        result = run_task(get_task(task_id).task_text, env, PerceptionFactory("oracle").for_env(env))
    finally:
        world.close()
    assert result.success, (result.reason, [s.to_dict()["servo"] and s.iterations for s in result.stages])


def test_sim_image_up_turns_the_rolled_drawer_view_upright():
    """The drawer row's start pose rolls the camera a quarter turn (the fingers close across the horizontal
    handle); the environment's image_up says so, and turned by it the drawer handle lies horizontal."""
    pytest.importorskip("pybullet")
    from langservo.perception.upright import quarter_turns, turn_image
    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world

    world = make_sim_world(96)
    try:
        env = SimTaskEnvironment.reset(world, "po03", 3788406601, view="front")  # seed 0's first attempt
        up = env.image_up()
        env.camera_image()
        handle = env.mask("the drawer handle")
        k = quarter_turns(up)
        assert np.hypot(*up) > 0.5 and k in (1, 3)
        vs, us = np.nonzero(turn_image(handle[..., None], k)[..., 0])
        assert np.ptp(us) > 2 * np.ptp(vs)  # wider than tall once upright
        vs, us = np.nonzero(handle)
        assert np.ptp(vs) > 2 * np.ptp(us)  # as the camera sees it: upright bar
        env = SimTaskEnvironment.reset(world, "rg01", 0, view="top")
        assert quarter_turns(env.image_up()) == 0  # looking down: no up to turn to
    finally:
        world.close()
