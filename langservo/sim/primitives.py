"""Motion primitives that finish a task after the servo stage converged.

They may use the simulator's kinematics (ray tests, link poses, joint axes): the servo stage
brought the gripper point (or the carried object's feature point) onto the target in the image,
and the primitive turns that image alignment into a 3-D motion:

- `grasp`: cast the ray through the aligned pixel (default the gripper point (W/2, 4H/5); rays
  within 12 px are tried when it meets no object), take the hit link; the grasp point keeps the
  hit's sideways coordinate (horizontal, across the approach) and takes the link centre's
  otherwise (at most 3.5 cm past the link's near side along the approach: its bounding box's for
  downward approaches, where the line through the grasp point first meets it for sideways ones;
  fingertips >= 1 mm above what it lies on for downward approaches). Go to a pre-grasp 8 cm before
  it along the approach axis (hand orientation unchanged), descend along the approach axis, close;
  fingers shut on nothing are a missed grasp, reported before lifting; else lift 15 cm.
- `place`: cast the ray through the aligned pixel past the carried object onto the container, move
  the carried object over that point above the container's rim, lower it, open, retract.
- `pull`: grasp the handle, then move the hand with the joint: rigidly along the drawer's sliding
  axis; for a door, the gripper point along the handle's arc around the hinge, the hand turning with
  the door as far as the arm reaches and the handle turning in the pinch past that
  (`SimRobot.pivot_grasp`).
- `pour`: move the bottle's mouth over the plate point, tilt the bottle about the fingers' axis.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from langservo.outcome import PrimitiveOutcome
from langservo.pixels import at_width
from langservo.sim.camera import pixel_ray
from langservo.sim.physics import joint_info
from langservo.sim.pose import Pose
from langservo.sim.robot import SimRobot
from langservo.sim.world import SceneObject, SimWorld

# Finger width (m) under which closed fingers hold nothing between them: a missed grasp.
MISSED_WIDTH = 0.002
# How far round the aligned pixel (px at the reference width) rays look for an object when its own ray
# misses: a mask's centroid can fall just off a curved object.
SEARCH_PX = 12.0
# Grasp: how far past the hit link's near side the gripper point may reach (the fingers are 5 cm long).
GRASP_DEPTH = 0.035
# Grasp approach: the hand goes first to this far before the grasp point along the approach axis, so
# that it descends onto the object along that axis and not sideways through it (m).
PREGRASP = 0.08
HANDLE_PREGRASP = 0.06  # a handle stands close in front of its door: less room to approach
LIFT = 0.15  # m the grasp lifts the held object
# After a place the hand backs off along its approach axis and rises, clear of the released object (m).
RETRACT_BACK = 0.08
RETRACT_UP = 0.05


@dataclass(frozen=True)
class RayHit:
    body: int
    link: int
    point: np.ndarray  # (3,) world m


def _ray(world: SimWorld, pixel: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """The camera ray through `pixel` (default gripper point): its origin and unit direction (world)."""
    cam = world.robot.camera_pose()
    u, v = pixel if pixel is not None else world.camera.gripper_pixel
    return cam.t.copy(), cam.R @ pixel_ray(u, v, world.camera)


def cast_pixel(world: SimWorld, pixel: tuple[float, float] | None, exclude: Iterable[int] = ()) -> RayHit | None:
    """First surface along the camera ray through `pixel` (default gripper point), skipping bodies."""
    start, d = _ray(world, pixel)
    skip = set(exclude) | {world.robot.body}
    step, last = 1e-3, None
    for _ in range(24):  # step past skipped bodies (fingers, hand, the carried object, its contents)
        end = start + d * 2.5
        hit = pb.rayTest(start.tolist(), end.tolist(), physicsClientId=world.client)[0]
        if hit[0] < 0:
            return None
        point = np.array(hit[3])
        if hit[0] not in skip:
            return RayHit(hit[0], hit[1], point)
        # A ray started inside a skipped body hits it again at once; double the step each time it
        # does, so a 10 cm carried object is crossed in a few tests (1 mm steps gave up inside it).
        step = step * 2 if (hit[0], hit[1]) == last else 1e-3
        last = (hit[0], hit[1])
        start = point + d * step
    return None


def cast_near(world: SimWorld, pixel: tuple[float, float] | None, radius_px: float = 0.0,
              exclude: Iterable[int] = ()) -> RayHit | None:
    """`cast_pixel`, and when that hits nothing movable, the nearest object hit on rings of rays
    up to `radius_px` around the pixel (a mask's centroid can fall just off a curved object)."""
    hit = cast_pixel(world, pixel, exclude)
    if (hit is not None and hit.body not in world.static_bodies) or radius_px <= 0:
        return hit
    u0, v0 = pixel if pixel is not None else world.camera.gripper_pixel
    for r in np.arange(2.0, radius_px + 1e-9, 2.0):
        for a in np.linspace(0, 2 * math.pi, 16, endpoint=False):
            h = cast_pixel(world, (u0 + r * math.cos(a), v0 + r * math.sin(a)), exclude)
            if h is not None and h.body not in world.static_bodies:
                return h
    return hit


def _aabb(world: SimWorld, body: int, link: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    if link is None:
        lo, hi = pb.getAABB(body, -1, physicsClientId=world.client)
        lo, hi = np.array(lo), np.array(hi)
        for j in range(pb.getNumJoints(body, physicsClientId=world.client)):
            a, b = pb.getAABB(body, j, physicsClientId=world.client)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        return lo, hi
    lo, hi = pb.getAABB(body, link, physicsClientId=world.client)
    return np.array(lo), np.array(hi)


def _owner(world: SimWorld, body: int) -> SceneObject | None:
    for o in world.objects:
        if o.body == body or body in o.particles:
            return o
    return None


def grasp(world: SimWorld, pixel: tuple[float, float] | None = None, depth: float = GRASP_DEPTH,
          lift: float = LIFT, pregrasp: float = PREGRASP, search_px: float = SEARCH_PX) -> PrimitiveOutcome:
    """Descend along the approach axis onto what the pixel's ray hits, close, lift `lift` m.

    When the ray meets no object, rays within `search_px` (at the reference width; scaled) are tried."""
    robot = world.robot
    robot.open_gripper()
    hit = cast_near(world, pixel, at_width(search_px, world.camera.width))
    if hit is None or hit.body in world.static_bodies:
        return PrimitiveOutcome("grasp", False, "grasp: no object on the ray through the aligned pixel")
    owner = _owner(world, hit.body)
    hand = robot.hand_pose()
    z = hand.R[:, 2]
    # Sideways (horizontal, across the approach; the fingers' axis when approaching from above)
    # the servo decided where to grasp: keep the ray hit's coordinate. Otherwise use the centre
    # of the hit link (of the whole container when the ray went into its contents), but reach
    # at most `depth` past the link's near side (the fingers are 5 cm long).
    side = np.cross([0.0, 0.0, 1.0], z)
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 0.3 else hand.R[:, 1]
    if owner is not None and hit.body in owner.particles:
        lo, hi = _aabb(world, owner.body)
    else:
        lo, hi = _aabb(world, hit.body, hit.link)
    c = (lo + hi) / 2
    goal = c + np.dot(hit.point - c, side) * side
    corners = np.array([[a, b, d] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for d in (lo[2], hi[2])])
    near = float(np.min(corners @ z))
    if z[2] >= -0.7:  # sideways: a box's corner lies up to 40% nearer than a round object's face
        near = max(near, _near_side(world, owner.body if owner is not None else hit.body, goal, z, near))
    if float(goal @ z) > near + depth:
        goal = goal + (near + depth - float(goal @ z)) * z
    if z[2] < -0.7:  # downward approach: fingertips no lower than just above what the object lies on
        goal[2] = max(goal[2], float(lo[2]) + 0.012)  # the fingertips reach 11 mm past the gripper point
    grasp_off = np.asarray(world.camera.grasp_point, dtype=float)

    def hand_at(point: np.ndarray) -> Pose:
        return Pose(hand.R, point - hand.R @ grasp_off)

    robot.move_hand_to(hand_at(goal - z * pregrasp), duration=0.4)
    dp, _ = robot.move_hand_to(hand_at(goal), duration=0.4, max_step=0.005)
    if dp > 0.01:
        return PrimitiveOutcome("grasp", False, f"grasp: could not reach the grasp pose (IK error {dp:.3f} m)")
    robot.close_gripper(prefer_body=hit.body if owner is None or hit.body == owner.body else owner.body)
    held = robot.holding()
    if held is None and robot.finger_width() < MISSED_WIDTH:
        # Shut fingers hold nothing: say so before lifting, rather than after an empty lift.
        return PrimitiveOutcome("grasp", False, "grasp: missed, the fingers closed fully on nothing")
    up = robot.hand_pose()
    robot.move_hand_to(Pose(up.R, up.t + np.array([0, 0, lift])), duration=0.6)
    world.step_time(0.2)
    if held is None:
        return PrimitiveOutcome("grasp", False, "grasp: the fingers closed on nothing")
    return PrimitiveOutcome("grasp", True, "grasp: closed on an object and lifted")


def _near_side(world: SimWorld, body: int, point: np.ndarray, z: np.ndarray, fallback: float) -> float:
    """Where the approach line through `point` first meets `body` (its coordinate along `z`);
    `fallback` when the line misses it. Other bodies on the line (particles, the table) are passed."""
    start, end = point - z * 0.4, point + z * 0.4
    for _ in range(8):
        hit = pb.rayTest(start.tolist(), end.tolist(), physicsClientId=world.client)[0]
        if hit[0] < 0:
            return fallback
        p = np.array(hit[3])
        if hit[0] == body:
            return float(p @ z)
        start = p + z * 1e-3
    return fallback


def _held_and_below(world: SimWorld, pixel: tuple[float, float] | None, verb: str,
                    what: str) -> tuple[tuple[int, int], RayHit] | PrimitiveOutcome:
    """The held (body, link) and what the ray through `pixel` meets past it and its contents (the
    container / plate), or the failed result that says which is missing."""
    held = world.robot.holding()
    if held is None:
        return PrimitiveOutcome(verb, False, f"{verb}: nothing is held")
    owner = _owner(world, held[0])
    exclude = {held[0]} | (set(owner.particles) if owner else set())
    hit = cast_near(world, pixel, at_width(SEARCH_PX, world.camera.width), exclude)
    if hit is None or hit.body in world.static_bodies:
        return PrimitiveOutcome(verb, False, f"{verb}: no {what} on the ray through the aligned pixel")
    return held, hit


def _through(world: SimWorld, origin: np.ndarray, direction: np.ndarray, body: int) -> np.ndarray | None:
    """The middle of the ray's chord through `body` (where it enters, past the arm's own links, and
    where it leaves); None when the ray meets something else first."""
    entry = _first_on(world, origin, direction, body)
    if entry is None:
        return None
    start, exit_ = entry + direction * 0.5, entry
    for _ in range(8):  # back along the ray, past what lies beyond the body (container, table)
        hit = pb.rayTest(start.tolist(), entry.tolist(), physicsClientId=world.client)[0]
        if hit[0] < 0:
            break
        if hit[0] == body:
            exit_ = np.array(hit[3])
            break
        start = np.array(hit[3]) - direction * 1e-3
    return (entry + exit_) / 2


def _first_on(world: SimWorld, origin: np.ndarray, direction: np.ndarray, body: int) -> np.ndarray | None:
    """Where the ray first meets `body`, past the arm's own links; None when something else comes first."""
    start = origin
    for _ in range(8):
        hit = pb.rayTest(start.tolist(), (start + direction * 2.5).tolist(), physicsClientId=world.client)[0]
        if hit[0] < 0:
            return None
        point = np.array(hit[3])
        if hit[0] == body:
            return point
        if hit[0] != world.robot.body:
            return None
        start = point + direction * 1e-3
    return None


def place(world: SimWorld, pixel: tuple[float, float] | None = None, clearance: float = 0.01) -> PrimitiveOutcome:
    """Carry the held object over the container seen through `pixel`, lower it, open, retract.

    The servo aligned the two along the camera ray through `pixel`: the held object's point on that ray
    (the middle of the ray's chord through it) goes over where the ray crosses the container's rim plane
    (the top of its box), then straight down.
    (An oblique ray meets a deep container's floor far from where it enters it.)"""
    robot = world.robot
    found = _held_and_below(world, pixel, "place", "container")
    if isinstance(found, PrimitiveOutcome):
        return found
    held, hit = found
    c_lo, c_hi = _aabb(world, hit.body)
    o_lo, o_hi = _aabb(world, held[0])
    origin, d = _ray(world, pixel)
    aim = origin + d * (c_hi[2] - origin[2]) / d[2] if d[2] < -1e-3 else hit.point
    ref = _through(world, origin, d, held[0])
    if ref is None:
        ref = (o_lo + o_hi) / 2
    safe = max(c_hi[2], o_lo[2]) + clearance + 0.02
    hand = robot.hand_pose()
    shift = np.array([aim[0] - ref[0], aim[1] - ref[1], safe - o_lo[2]])
    robot.move_hand_to(Pose(hand.R, hand.t + np.array([0, 0, shift[2]])), duration=0.4)
    hand = robot.hand_pose()
    robot.move_hand_to(Pose(hand.R, hand.t + np.array([shift[0], shift[1], 0])), duration=0.6)
    o_lo, _ = _aabb(world, held[0])
    floor = hit.point[2] + clearance
    hand = robot.hand_pose()
    robot.move_hand_to(Pose(hand.R, hand.t + np.array([0, 0, min(0.0, floor - o_lo[2])])), duration=0.5,
                       max_step=0.005)
    robot.open_gripper()
    hand = robot.hand_pose()
    robot.move_hand_to(Pose(hand.R, hand.t - hand.R[:, 2] * RETRACT_BACK + np.array([0, 0, RETRACT_UP])),
                       duration=0.4)
    world.step_time(1.0)
    return PrimitiveOutcome("place", True, "place: released over the container")


def pull(world: SimWorld, obj: SceneObject, joint_link: int, pixel: tuple[float, float] | None = None,
         fraction: float = 0.95, duration: float = 2.0) -> PrimitiveOutcome:
    """Grasp the handle seen at `pixel`, then pull the door/drawer joint `joint_link` open."""
    robot = world.robot
    g = grasp(world, pixel, lift=0.0, pregrasp=HANDLE_PREGRASP)
    held = robot.holding()
    if held is None or held[0] != obj.body:
        return PrimitiveOutcome("pull", False, f"pull: handle not grasped ({g.reason})")
    if not _moves_with(world, obj.body, held[1], joint_link):
        # E.g. a door's handle held for the drawer: pulling along the drawer would only drag the fingers
        # over a part that cannot follow.
        return PrimitiveOutcome("pull", False, f"pull: grasped {_link_name(world, obj.body, held[1])}, which the "
                                      f"joint of {_link_name(world, obj.body, joint_link)} does not move")
    info = joint_info(world.client, obj.body, joint_link)
    lower, upper = info.lower_limit, info.upper_limit
    parent = info.parent_index
    # The joint frame is given relative to the parent's centre-of-mass frame.
    ppos, porn = ((pb.getBasePositionAndOrientation(obj.body, physicsClientId=world.client)) if parent < 0 else
                  pb.getLinkState(obj.body, parent, computeForwardKinematics=True, physicsClientId=world.client)[0:2])
    parent_pose = Pose.from_pb(ppos, porn)
    joint_frame = parent_pose.compose(Pose.from_pb(info.parent_frame_position, info.parent_frame_orientation))
    axis = joint_frame.R @ np.array(info.axis)
    origin = joint_frame.t
    start = robot.hand_pose()
    revolute = info.type != pb.JOINT_PRISMATIC
    if revolute:
        # The gripper point follows the handle's arc; the handle turns in the pinch
        # (SimRobot.pivot_grasp), so the hand need not turn with the door (see _door_hand).
        robot.pivot_grasp()
    tool = robot.tool_pose().t
    turn = 0.0  # how far the hand has turned about the hinge axis (rad)
    q0 = pb.getJointState(obj.body, joint_link, physicsClientId=world.client)[0]
    travel = fraction * (upper - lower) - (q0 - lower)
    steps = max(10, int(abs(travel) / (0.03 if revolute else 0.01)))
    for k in range(1, steps + 1):
        a = travel * k / steps
        if not revolute:
            target = Pose(start.R, start.t + axis * a)
        else:
            target, turn = _door_hand(robot, start, tool, origin, axis, a, turn)
        dp, _ = robot.move_hand_to(target, duration=duration / steps)
        if dp > 0.03:
            break
    robot.open_gripper()
    world.step_time(0.3)
    q1 = pb.getJointState(obj.body, joint_link, physicsClientId=world.client)[0]
    moved = f"{math.degrees(q1 - q0):.1f} deg" if info.type == pb.JOINT_REVOLUTE else f"{(q1 - q0) * 100:.1f} cm"
    return PrimitiveOutcome("pull", True, f"pull: moved the hand along the joint; it opened {moved}")


def _door_hand(robot: SimRobot, start: Pose, tool: np.ndarray, origin: np.ndarray, axis: np.ndarray,
               angle: float, turn: float) -> tuple[Pose, float]:
    """The hand pose for a door opened `angle` rad past the grasp, and how far it turns the hand.

    The gripper point (`tool`, world m, at the grasp) goes round the hinge (`origin`, `axis`) with the
    handle. The hand turns about the hinge axis with the door when the arm reaches that from its
    current joints; else it keeps its last turn, else half of it, else none, whichever it reaches
    first. A hand turning rigidly with the door ran the wrist into its limit after 20 deg from some
    servoed start poses; a hand that never turns reaches less far with others (56 deg against 84)
    and knocks its side against the door."""
    k = axis / np.linalg.norm(axis)
    at = origin + Rotation.from_rotvec(k * angle).as_matrix() @ (tool - origin)  # the grasped point now
    grip = start.R.T @ (tool - start.t)  # the gripper point in the hand frame

    def hand(b: float) -> Pose:
        R = Rotation.from_rotvec(k * b).as_matrix() @ start.R
        return Pose(R, at - R @ grip)

    for b in (angle, turn, turn / 2, 0.0):
        pose = hand(b)
        if _reachable(robot, pose):
            return pose, b
    return hand(turn), turn


def _reachable(robot: SimRobot, hand: Pose) -> bool:
    """Whether the arm reaches `hand` from its current joints without re-seeding the IK (the turn
    that needs no other arm configuration); the arm is left where it was."""
    q = robot.joint_positions()
    _, dp, dr = robot.solve_ik(hand, restarts=0)
    robot.reset_joints(q)
    return dp < 1e-3 and dr < 1e-2


def _moves_with(world: SimWorld, body: int, link: int, joint_link: int) -> bool:
    """Whether `link` of `body` is `joint_link` or hangs below it (moves when that joint moves)."""
    while link >= 0:
        if link == joint_link:
            return True
        link = joint_info(world.client, body, link).parent_index
    return False


def _link_name(world: SimWorld, body: int, link: int) -> str:
    """A link's name for messages ("the base" for -1), underscores as spaces."""
    if link < 0:
        return "the base"
    return "the " + joint_info(world.client, body, link).link_name.decode().replace("_", " ")


def pour(world: SimWorld, pixel: tuple[float, float] | None = None, tilt: float = math.radians(125),
         height: float = 0.1, duration: float = 2.0) -> PrimitiveOutcome:
    """Move the held bottle's mouth above the plate point seen through `pixel`, then tilt it."""
    robot = world.robot
    found = _held_and_below(world, pixel, "pour", "plate")
    if isinstance(found, PrimitiveOutcome):
        return found
    held, hit = found
    lo, hi = _aabb(world, held[0])
    mouth = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]])
    hand = robot.hand_pose()
    robot.move_hand_to(Pose(hand.R, hand.t + np.array([0, 0, max(0.0, hit.point[2] + height - mouth[2])])),
                       duration=0.5)
    lo, hi = _aabb(world, held[0])
    mouth = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]])
    hand = robot.hand_pose()
    goal = np.array([hit.point[0], hit.point[1], hit.point[2] + height])
    # At most 0.15 m/s so that the pepper stays in the open bottle.
    robot.move_hand_to(Pose(hand.R, hand.t + goal - mouth),
                       duration=max(0.8, float(np.linalg.norm(goal - mouth)) / 0.15))
    hand = robot.hand_pose()
    # Tilt about a horizontal axis through the mouth: the fingers' closing axis, made horizontal.
    axis = hand.R[:, 1] - np.dot(hand.R[:, 1], [0, 0, 1]) * np.array([0, 0, 1.0])
    if np.linalg.norm(axis) < 1e-3:
        axis = np.cross([0, 0, 1.0], hand.R[:, 2])
    axis /= np.linalg.norm(axis)
    # Tilt towards whichever side the arm reaches better (checked kinematically at 2/3 and full tilt).
    q_now = robot.joint_positions()

    def reach_error(sign: float) -> float:
        err = 0.0
        for frac in (2 / 3, 1.0):
            Rt = Rotation.from_rotvec(axis * sign * tilt * frac).as_matrix()
            _, dp, dr = robot.solve_ik(Pose(Rt @ hand.R, goal + Rt @ (hand.t - goal)), restarts=3)
            err += dp + 0.05 * dr
        robot.reset_joints(q_now)
        return err

    if reach_error(-1.0) < reach_error(1.0):
        axis = -axis
    steps = 15
    for k in range(1, steps + 1):
        Rt = Rotation.from_rotvec(axis * tilt * k / steps).as_matrix()
        # Few IK restarts: near the end of the tilt the wrist is at its limits and the bottle
        # tilts as far as the arm allows.
        robot.move_hand_to(Pose(Rt @ hand.R, goal + Rt @ (hand.t - goal)), duration=duration / steps,
                           max_step=0.03, restarts=2)
    world.step_time(1.5)
    return PrimitiveOutcome("pour", True, "pour: tilted the bottle over the plate")
