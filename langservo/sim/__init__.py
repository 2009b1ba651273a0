"""langservo.sim: PyBullet tabletop with an eye-in-hand Franka Panda, the paper's objects and tasks.

Quick use::

    import numpy as np
    from langservo.sim import SimWorld, SimConfig

    world = SimWorld(SimConfig(image_size=336))          # PyBullet DIRECT, TinyRenderer
    rng = np.random.default_rng(0)

    # data generation: random objects + distractors, random eye-in-hand pose
    from langservo.sim.random_scenes import reset_random_scene
    reset_random_scene(world, rng, n_objects=(2, 5), view=None)   # view: "top" | "front" | "random" | None
    obs = world.observe()            # Observation(rgb (H,W,3) uint8, depth (H,W) float32 m, seg (H,W) int32,
                                     # camera Pose)
    for ref in world.referents(obs): # visible objects/parts: Referent(phrase, phrases, mask (H,W) bool, kind, name)
        ...
    mask = world.mask_for("the lemon", obs)   # GT mask; KeyError unknown phrase, LookupError absent/ambiguous

    # suite tasks
    from langservo.sim.tasks import reset_task
    scene = reset_task(world, "rg01", rng, view=None, distractors=(0, 2))   # TaskScene; view "top" | "front" | None
    scene.grasp_prompt, scene.place_prompt   # l1/l2 phrases: what to servo on in each stage (place_prompt None
                                             # for object-gripper rows)
    scene.mask(phrase, obs)                  # = world.mask_for (oracle perception)
    robot = world.robot                      # SimRobot, implements langservo.robot.Robot
    ...grasp-stage servo with robot.command_velocity(v, dt) / robot.positions() on world.observe()...
    scene.finish(grasp_pixel=None)           # the context's primitive for the current stage:
        # reach-and-grasp / pick-and-place / pour (stage "grasp"): scene.grasp(pixel) descend, close, lift
        # pull-open: scene.pull(pixel) grasp the handle and pull along the joint
    scene.view_place_target(rng)             # object-object rows: teleport (carrying the object) to a top view of l2
    ...place-stage servo (carried features vs target features)...
    scene.finish(place_pixel=(u, v))         # stage "place": scene.place(pixel) / scene.pour(pixel); the pixel is the
                                             # target feature point the servo aligned the carried point with
    scene.success() -> bool, scene.reason() -> str, scene.check() -> (bool, str)
    # Each primitive returns a langservo.outcome.PrimitiveOutcome(name, ok, reason); scene.log keeps the reasons.

    # scripted stand-ins for the servo stage (ground truth; tests/demos only)
    from langservo.sim.scripted import align_gripper, align_carried

Success checks (tasks.py): reach-and-grasp: target held and lifted >= 5 cm; pick-and-place: carried
object released, touching the container and not the table, centre inside the container's footprint;
pull-open: joint opened >= 60% of its range (doors 0..90 deg -> >= 54 deg; drawer 0..18 cm -> >= 10.8
cm); grasp-and-pour: >= 8 of the 16 pepper particles within the plate's radius and <= 4 cm above it.

Camera (`camera.CameraConfig`): square 336 px by default, vertical fov 70 deg, principal point at
the image centre. It is fixed to the `panda_hand` link 6.5 cm off the approach axis (hand +x) in the
flange plane, image x along the fingers' closing axis, pitched so that the gripper point (between
the fingertips, 10.5 cm along the hand z axis) projects to (W/2, 4H/5) exactly; the fingers are
visible at the bottom of the image, the hand body covers roughly the bottom 12% of the rows.

Frames: world z up, table top z = 0, robot base at the origin facing +x. Camera frame: OpenCV
axes (x right, y down, z forward). Segmentation values: objectId + ((linkIndex + 1) << 24),
-1 background (PyBullet's ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX).

Robot (`SimRobot`, config `SimRobotConfig`): Cartesian velocity in the camera frame (or "tool"
frame at the gripper point) over configurable axes (default ("vx","vy","vz","wz")), or joint
velocities of the 7 arm joints. Kinematic arm (IK + resetJointState per 1/20 s sub-step, real
physics for everything else). Grasps: after the fingers close and stall, a fixed constraint between the
hand and the link that both fingers pinch (contact normals along the closing axis; the primitive's
target preferred) holds the object until the gripper opens.

Speed: the table top is drawn by ray casting (flat colour, exact depth/segmentation) instead of by
TinyRenderer, and the arm links behind the camera have no visual meshes (`render_arm=False`);
`python bench/sim.py` measures a control iteration (command + physics + render + oracle mask).

Modules: `config` (SimConfig, SimRobotConfig), `camera`, `objects` (catalogue), `shapes`/`urdf`
(URDF generation from primitives, cached), `panda`, `pose` (Pose, rotvec, expmap), `physics` (the
client, its clock, JointInfo), `robot` (SimRobot), `views` (start poses), `world` (SimWorld),
`random_scenes` (data generation scenes), `tasks` (reset_task, TaskScene, success checks),
`primitives` (grasp/place/pull/pour).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

# The names load on first access (see `langservo.lazy`): `import langservo.sim` does not import pybullet.
_EXPORTS: dict[str, str] = {
    "CameraConfig": "camera",
    "SimConfig": "config", "SimRobotConfig": "config",
    "Catalogue": "objects", "ObjectSpec": "objects", "PartSpec": "objects", "catalogue": "objects",
    "Pose": "pose", "SimRobot": "robot",
    "Observation": "world", "Referent": "world", "SceneObject": "world", "SimWorld": "world",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .camera import CameraConfig
    from .config import SimConfig, SimRobotConfig
    from .objects import Catalogue, ObjectSpec, PartSpec, catalogue
    from .pose import Pose
    from .robot import SimRobot
    from .world import Observation, Referent, SceneObject, SimWorld

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
