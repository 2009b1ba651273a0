"""Task scenes, SimRobot and success checks of langservo.sim (scripted with sim kinematics)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from langservo.robot import Robot
from langservo.sim import SimConfig, SimRobotConfig, SimWorld, panda, primitives
from langservo.sim.pose import Pose
from langservo.sim.scripted import align_carried, align_gripper
from langservo.sim.tasks import reset_task
from langservo.tasktable import load_tasks


def make_world(size: int = 64, **robot) -> SimWorld:
    return SimWorld(SimConfig(image_size=size, robot=SimRobotConfig(**robot)))


def test_every_task_builds_with_its_target_in_view():
    with make_world(64) as world:
        rng = np.random.default_rng(0)
        for row in load_tasks():
            scene = reset_task(world, row.id, rng, distractors=0)
            obs = world.observe()
            mask = scene.mask(scene.grasp_prompt, obs)
            assert scene.start_view_ok and mask.sum() >= 6, f"{row.id}: {scene.grasp_prompt!r} not in view"
            if scene.place_prompt:
                assert world.resolve(scene.place_prompt)[0] is scene.target


def test_task_views_and_bad_view():
    with make_world(64) as world:
        rng = np.random.default_rng(1)
        assert reset_task(world, "rg12", rng, view="front").view == "front"
        assert reset_task(world, "rg12", rng, view="top").view == "top"
        with pytest.raises(ValueError, match="view"):
            reset_task(world, "rg12", rng, view="sideways")
        with pytest.raises(KeyError, match="unknown task id"):
            reset_task(world, "xx99", rng)


def test_distractors_can_be_drawn_from_chosen_objects():
    with make_world(64) as world:
        for seed in range(3):
            scene = reset_task(world, "rg25", np.random.default_rng(seed), distractors=2,
                                     distractor_names=["spoon", "butter knife", "apple"])
            names = {o.spec.name for o in scene.distractors}
            assert len(names) == 2 and names <= {"spoon", "butter knife", "apple"}
        # An allowed object sharing a phrase with the scene (the fork itself) is still left out.
        scene = reset_task(world, "rg25", np.random.default_rng(0), distractors=2, distractor_names=["fork", "spoon"])
        assert [o.spec.name for o in scene.distractors] == ["spoon"]


def test_table_colour_can_be_changed_and_restored():
    with make_world(32) as world:
        reset_task(world, "rg01", np.random.default_rng(0), view="top", distractors=0)
        default = world.observe().rgb.copy()
        world.set_table_color([0.2, 0.4, 0.9])
        painted = world.observe().rgb
        table = world.observe().seg == world.table
        assert table.mean() > 0.2
        assert np.abs(painted[table].astype(int) - np.array([46, 93, 211])).max() <= 1  # x 255 x 0.92 (lit)
        world.set_table_color(None)
        assert np.array_equal(world.observe().rgb, default)
        with pytest.raises(ValueError, match="table colour"):
            world.set_table_color([0.2, 2.0, 0.5])


def test_robot_protocol_cartesian_integrates_executed_motion():
    with make_world(64) as world:
        reset_task(world, "rg01", np.random.default_rng(2), view="top", distractors=0)
        robot = world.robot
        assert isinstance(robot, Robot)
        assert robot.control_space == "cartesian" and robot.axis_names == ("vx", "vy", "vz", "wz")
        cam0 = robot.camera_pose()
        p0 = robot.positions()
        robot.command_velocity(np.array([0.05, 0.0, 0.02, 0.3]), 0.2)
        dq = robot.positions() - p0
        assert np.allclose(dq, [0.01, 0.0, 0.004, 0.06], atol=1e-3)
        cam1 = robot.camera_pose()
        assert np.allclose(cam0.R.T @ (cam1.t - cam0.t), [0.01, 0.0, 0.004], atol=1e-3)
        # limits clip; shape errors are explained
        robot.command_velocity(np.array([10.0, 0, 0, 0]), 0.1)
        assert robot.positions()[0] - dq[0] - p0[0] == pytest.approx(0.1 * robot.velocity_limits()[0], abs=1e-3)
        with pytest.raises(ValueError, match="shape"):
            robot.command_velocity(np.zeros(3), 0.1)
        assert robot.camera_image().shape == (64, 64, 3)


def test_robot_joint_mode():
    with make_world(64, control_space="joint") as world:
        robot = world.robot
        assert robot.dof == 7 and robot.control_space == "joint"
        q0 = robot.positions()
        robot.command_velocity(np.full(7, 0.2), 0.1)
        assert np.allclose(robot.positions() - q0, 0.02, atol=1e-4)


def test_reach_and_grasp_success_and_failure():
    with make_world(96) as world:
        scene = reset_task(world, "rg01", np.random.default_rng(0), view="top", distractors=0)
        assert not scene.success()
        align_gripper(world, scene.grasp_object)
        assert scene.grasp().ok
        ok, reason = scene.check()
        assert ok, reason
        # failure: close on the empty table far from the apple
        scene = reset_task(world, "rg01", np.random.default_rng(0), view="top", distractors=0)
        world.robot.solve_ik(Pose(world.robot.hand_pose().R, np.array([0.45, 0.3, 0.25])))
        scene.grasp(pixel=(48.0, 76.8))
        ok, reason = scene.check()
        assert not ok and "not held" in reason


@pytest.mark.parametrize("tid", ["rg28", "rg29"])
def test_a_named_part_must_be_what_is_held(tid):
    # "grasp the handle of the claw hammer" is not done by lifting the hammer by its head.
    with make_world(96) as world:
        scene = reset_task(world, tid, np.random.default_rng(0), view="top", distractors=0)
        handle = scene.target_part
        assert handle is not None and "handle" in handle.name
        head = next(p for p in scene.target.spec.parts if p.name != handle.name)
        align_gripper(world, scene.target, head.name, across_long_axis=True)
        assert scene.grasp().ok
        assert world.robot.holding() == (scene.target.body, scene.target.link_index(head))
        ok, reason = scene.check()
        assert not ok and f"held by the {head.name}, not the {handle.name}" in reason, reason
        scene = reset_task(world, tid, np.random.default_rng(0), view="top", distractors=0)
        align_gripper(world, scene.target, handle.name, across_long_axis=True)
        assert scene.grasp().ok
        ok, reason = scene.check()
        assert ok, reason


def test_pick_and_place_success_and_failure():
    with make_world(96) as world:
        scene = reset_task(world, "pp02", np.random.default_rng(0), view="top", distractors=0)
        align_gripper(world, scene.carried)
        assert scene.grasp().ok and scene.stage == "place"
        assert scene.view_place_target(np.random.default_rng(0))
        px = align_carried(world, scene.carried, scene.target)
        scene.place(px)
        ok, reason = scene.check()
        assert ok, reason
        # failure: let go over the bare table
        scene = reset_task(world, "pp02", np.random.default_rng(0), view="top", distractors=0)
        align_gripper(world, scene.carried)
        scene.grasp()
        hand = world.robot.hand_pose()
        world.robot.move_hand_to(Pose(hand.R, np.array([0.42, 0.3, hand.t[2]])))
        world.robot.open_gripper()
        world.step_time(1.0)
        ok, reason = scene.check()
        assert not ok and "table" in reason


def test_place_lowers_the_held_object_along_the_aligned_ray():
    # The place view's ray is oblique: aimed with the ray's entry point on the lemon (its near
    # surface), the lemon landed 1.5-1.8 cm off the bowl's axis; with the middle of the ray's chord
    # through it, 0.04-0.14 cm.
    with make_world(96) as world:
        for seed in range(4):
            scene = reset_task(world, "pp02", np.random.default_rng(seed), view="top", distractors=0)
            align_gripper(world, scene.carried)
            assert scene.grasp().ok
            assert scene.view_place_target(np.random.default_rng(seed))
            scene.place(align_carried(world, scene.carried, scene.target))
            ok, reason = scene.check()
            assert ok, reason
            lemon, bowl = (np.array(pb.getBasePositionAndOrientation(o.body, physicsClientId=world.client)[0])
                           for o in (scene.carried, scene.target))
            assert np.hypot(*(lemon - bowl)[:2]) < 0.005, f"seed {seed}: {lemon - bowl}"


def _in_hand(world, body: int) -> Pose:
    pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=world.client)
    return world.robot.hand_pose().inverse().compose(Pose.from_pb(pos, orn))


def test_place_view_sees_the_container_past_the_object_in_the_hand():
    # The viewing pose is judged with the object in the hand moved along: checked with the tea bag left
    # behind where it was grasped, some poses showed the tea cup only past the bag (19 px of 336 x 336).
    from langservo.sim.tasks import PLACE_VIEW_PIXELS

    with make_world(96) as world:
        for seed in range(8):
            rng = np.random.default_rng(500 + seed)
            scene = reset_task(world, "pp07", rng)
            align_gripper(world, scene.carried)
            if not scene.grasp().ok:
                continue
            in_hand = _in_hand(world, scene.carried.body)
            assert scene.view_place_target(rng)
            assert world.robot.holding() is not None and world.robot.holding()[0] == scene.carried.body
            now = _in_hand(world, scene.carried.body)
            assert np.linalg.norm(now.t - in_hand.t) < 0.01, "the carried object did not move with the hand"
            visible = int(scene.mask(scene.place_prompt, world.observe()).sum())
            assert visible >= PLACE_VIEW_PIXELS * 96 * 96, f"seed {seed}: the tea cup shows {visible} px"


def test_teleporting_the_arm_keeps_the_grip_on_the_held_object():
    # The fingers of a grasp stall on the object short of shut; teleporting them to their target (shut)
    # sank them into it and the contact solver pushed the object out along the fingers: a lemon slid
    # 3 cm after a place-stage viewing pose and stayed behind when the hand went down to place it.
    with make_world(96) as world:
        scene = reset_task(world, "pp02", np.random.default_rng(3), distractors=0)
        align_gripper(world, scene.carried)
        assert scene.grasp().ok
        robot = world.robot
        width, before = robot.finger_width(), _in_hand(world, scene.carried.body)
        robot.reset_joints(robot.joint_positions())
        world.step_time(0.3)
        after = _in_hand(world, scene.carried.body)
        assert abs(robot.finger_width() - width) < 1e-3
        assert np.linalg.norm(after.t - before.t) < 0.003, f"the lemon slid {after.t - before.t} m in the hand"
        rng = np.random.default_rng(4)
        assert scene.view_place_target(rng)
        after = _in_hand(world, scene.carried.body)
        assert np.linalg.norm(after.t - before.t) < 0.01, "the lemon slid in the hand at the viewing pose"


@pytest.mark.parametrize("seed", [1, 4])
def test_a_round_object_stays_put_in_the_hand_while_it_is_carried_down(seed):
    # The place primitive's moves: sideways over the container, then down fast. With a 300 N grasp
    # constraint the fingers' contact forces won: the apple swung round the hand and was left 10 cm
    # above the fingers, then dropped off the plate.
    with make_world(96) as world:
        scene = reset_task(world, "pp03", np.random.default_rng(seed), distractors=0)
        align_gripper(world, scene.carried)
        assert scene.grasp().ok
        assert scene.view_place_target(np.random.default_rng(seed))
        robot = world.robot
        before = _in_hand(world, scene.carried.body)
        hand = robot.hand_pose()
        robot.move_hand_to(Pose(hand.R, hand.t + np.array([-0.05, -0.04, 0.0])), duration=0.6)
        hand = robot.hand_pose()
        robot.move_hand_to(Pose(hand.R, hand.t + np.array([0.0, 0.0, -0.2])), duration=0.4, max_step=0.005)
        after = _in_hand(world, scene.carried.body)
        assert robot.holding() is not None
        assert np.linalg.norm(after.t - before.t) < 0.01, f"the apple moved {after.t - before.t} m in the hand"


def test_pull_open_drawer_success_and_failure():
    with make_world(96) as world:
        scene = reset_task(world, "po03", np.random.default_rng(1), distractors=0)
        ok, reason = scene.check()
        assert not ok and "opened" in reason
        align_gripper(world, scene.target, scene.target_part.name, across_long_axis=True)
        r = scene.pull()
        ok, reason = scene.check()
        assert ok, reason
        assert r.ok and "it opened" in r.reason and " cm" in r.reason
        # failure: a door's handle held for the drawer (the model took one for the other on rolled views)
        scene = reset_task(world, "po03", np.random.default_rng(1), distractors=0)
        door_handle = next(p.name for p in scene.target.spec.parts if "right" in p.name and "handle" in p.name)
        align_gripper(world, scene.target, door_handle, across_long_axis=True)
        r = scene.pull()
        assert (not r.ok and "grasped the right" in r.reason
                and "joint of the drawer does not move" in r.reason), r.reason
        assert not scene.check()[0]


@pytest.mark.parametrize("seed", [0, 2])
def test_pull_opens_a_door_past_the_wrists_limit(seed):
    """From these aligned start poses a hand turning rigidly with the right closet door ran joint 5
    into its limit after ~24 deg (25-27% of the range); with the handle turning in the pinch the
    door opens past the 60% the check asks."""
    with make_world(96) as world:
        scene = reset_task(world, "po02", np.random.default_rng(seed), distractors=0)
        align_gripper(world, scene.target, scene.target_part.name, across_long_axis=True)
        r = scene.pull()
        ok, reason = scene.check()
        assert r.ok and ok, reason
        assert world.robot.holding() is None  # let go of the handle at the end


def test_pivot_grasp_holds_the_handle_at_the_gripper_point():
    with make_world(64) as world:
        scene = reset_task(world, "po02", np.random.default_rng(1), distractors=0)
        robot = world.robot
        assert not robot.pivot_grasp()  # nothing held
        align_gripper(world, scene.target, scene.target_part.name, across_long_axis=True)
        assert primitives.grasp(world, None, lift=0.0).ok
        held = robot.holding()
        assert held is not None and held[0] == scene.target.body
        assert robot.pivot_grasp() and robot.holding() == held
        info = pb.getConstraintInfo(robot.grasp.constraint, physicsClientId=world.client)
        assert info[4] == pb.JOINT_POINT2POINT
        # Both pivot frames name the gripper point: the one on the hand and the one on the handle.
        grip = robot.tool_pose().t
        for body, link, pivot in ((robot.body, panda.HAND_LINK, info[6]), (held[0], held[1], info[7])):
            st = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=world.client)
            com = Pose.from_pb(st[0], st[1])
            assert np.linalg.norm(com.t + com.R @ np.asarray(pivot) - grip) < 1e-4


def test_pour_check_true_over_plate_false_over_table():
    """The pour check: bottle turned over above the plate vs above the bare table (scripted)."""
    for over_plate in (True, False):
        with make_world(64) as world:
            scene = reset_task(world, "gp01", np.random.default_rng(0), distractors=0)
            bottle, plate = scene.carried, scene.target
            pos, _ = pb.getBasePositionAndOrientation(plate.body, physicsClientId=world.client)
            x, y = (pos[0], pos[1]) if over_plate else (pos[0], pos[1] + (0.3 if pos[1] < 0 else -0.3))
            # Hold the bottle by its mouth 15 cm above (x, y), then tip it over about the mouth in 1 s.
            lo, hi = pb.getAABB(bottle.body, -1, physicsClientId=world.client)
            com, _ = pb.getBasePositionAndOrientation(bottle.body, physicsClientId=world.client)
            mouth = [0, 0, hi[2] - com[2]]
            shift = np.array([x, y, 0.15]) - np.array([com[0], com[1], hi[2]])
            for body in [bottle.body] + bottle.particles:  # teleport bottle and contents together
                p, q = pb.getBasePositionAndOrientation(body, physicsClientId=world.client)
                pb.resetBasePositionAndOrientation(body, np.array(p) + shift, q, physicsClientId=world.client)
            cid = pb.createConstraint(bottle.body, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], mouth,
                                      [x, y, 0.15], physicsClientId=world.client)
            pb.changeConstraint(cid, [x, y, 0.15], maxForce=200, physicsClientId=world.client)
            world.step_time(0.5)
            for k in range(1, 21):
                a = math.radians(150) * k / 20
                pb.changeConstraint(cid, [x, y, 0.15], pb.getQuaternionFromEuler([a, 0, 0]), maxForce=200,
                                    physicsClientId=world.client)
                world.step_time(0.05)
            world.step_time(1.5)
            ok, reason = scene.check()
            assert ok == over_plate, reason


def test_unknown_prompt_errors_are_clear():
    with make_world(64) as world:
        reset_task(world, "rg02", np.random.default_rng(0), distractors=0)
        obs = world.observe()
        with pytest.raises(KeyError, match="unknown phrase"):
            world.mask_for("the purple elephant", obs)


@pytest.mark.parametrize("azimuth_deg", [-52.0, 45.0])
def test_sideways_grasp_of_a_round_object_reaches_past_its_face(azimuth_deg):
    # Approached aslant of the world axes, the corner of the bottle's bounding box lies 4 cm
    # nearer than its round face: a grasp that stopped 3.5 cm past that corner closed in front
    # of the bottle.
    with make_world(96) as world:
        scene = reset_task(world, "rg18", np.random.default_rng(0), view="front", distractors=0)
        robot = world.robot
        hand = robot.hand_pose()
        z = hand.R[:, 2] * np.array([1.0, 1.0, 0.0])
        turn = math.radians(azimuth_deg) - math.atan2(z[1], z[0])
        R = Rotation.from_rotvec([0.0, 0.0, turn]).as_matrix() @ hand.R
        # Turned 45 deg about its axis, the bottle's bounding box (PyBullet's box around its turned
        # local box) is 1.4x its width across.
        bottle = np.array(pb.getBasePositionAndOrientation(scene.target.body, physicsClientId=world.client)[0])
        pb.resetBasePositionAndOrientation(scene.target.body, bottle.tolist(),
                                          pb.getQuaternionFromEuler([0.0, 0.0, math.pi / 4]),
                                          physicsClientId=world.client)
        robot.solve_ik(Pose(R, bottle - R[:, 2] * 0.3 + np.array([0.0, 0.0, 0.03])))
        align_gripper(world, scene.target)
        r = scene.grasp()
        assert r.ok, r.reason
        ok, reason = scene.check()
        assert ok, reason


def test_a_missed_grasp_is_reported_before_lifting():
    with make_world(96) as world:
        scene = reset_task(world, "rg01", np.random.default_rng(0), view="top", distractors=0)
        robot = world.robot
        apple = np.array(pb.getBasePositionAndOrientation(scene.target.body, physicsClientId=world.client)[0])
        align_gripper(world, scene.target)
        # Nudge the apple out from under the fingers after the ray picked it: they shut on air.
        real_close = robot.close_gripper

        def close_after_nudge(prefer_body=None):
            pb.resetBasePositionAndOrientation(scene.target.body, (apple + [0.0, 0.25, 0.0]).tolist(),
                                              [0, 0, 0, 1], physicsClientId=world.client)
            real_close(prefer_body)

        robot.close_gripper = close_after_nudge
        z_before = robot.hand_pose().t[2]
        r = scene.grasp()
        assert not r.ok and "missed" in r.reason and "closed fully" in r.reason, r.reason
        assert robot.finger_width() < primitives.MISSED_WIDTH
        assert robot.hand_pose().t[2] < z_before  # it descended and did not lift


def test_place_view_sees_most_of_the_container_past_the_object_in_the_hand():
    # The eyeglasses hid half the eyeglass box at some viewing poses that passed the pixel
    # count alone: the place stage then never saw the box's outline.
    from langservo.sim.tasks import PLACE_VIEW_SHARE

    with make_world(96) as world:
        shares = []
        for seed in range(4):
            rng = np.random.default_rng(700 + seed)
            scene = reset_task(world, "pp10", rng, view="top", distractors=0)
            align_gripper(world, scene.carried)
            if not scene.grasp().ok:
                continue
            assert scene.view_place_target(rng)
            seen = int(scene.mask(scene.place_prompt, world.observe()).sum())
            pos, orn = pb.getBasePositionAndOrientation(scene.carried.body, physicsClientId=world.client)
            pb.resetBasePositionAndOrientation(scene.carried.body, [pos[0], pos[1], pos[2] + 5], orn,
                                              physicsClientId=world.client)
            whole = int(scene.mask(scene.place_prompt, world.observe()).sum())
            shares.append(seen / whole)
        assert shares and min(shares) >= PLACE_VIEW_SHARE, shares
