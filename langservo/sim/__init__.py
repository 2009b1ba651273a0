"""langservo.sim: PyBullet tabletop with an eye-in-hand Franka Panda, the paper's objects and tasks.

Quick use::

    import numpy as np
    from langservo.sim import SimWorld, SimConfig

    world = SimWorld(SimConfig(image_size=336))          # PyBullet DIRECT, TinyRenderer
    rng = np.random.default_rng(0)

    # data generation: random objects + distractors, random eye-in-hand pose
    world.reset_random_scene(rng, n_objects=(2, 5), view=None)   # view: "top" | "front" | "random" | None
    obs = world.observe()            # Observation(rgb (H,W,3) uint8, depth (H,W) float32 m, seg (H,W) int32, camera Pose)
    for ref in world.referents(obs): # visible objects/parts: Referent(phrase, phrases, mask (H,W) bool, kind, name)
        ...
    mask = world.mask_for("the lemon", obs)   # GT mask; KeyError unknown phrase, LookupError absent/ambiguous

    # suite tasks
    scene = world.reset_task("rg01", rng, view=None)     # TaskScene; view "top" | "front" | None (random allowed)
    robot = world.robot                                  # SimRobot, implements langservo.robot.Robot
    ...servo with robot.command_velocity(v, dt) / robot.positions() ...
    scene.grasp()            # primitives after convergence (sim kinematics allowed there)
    scene.place(); scene.pull(); scene.pour()
    scene.success(), scene.reason()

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
velocities of the 7 arm joints. Kinematic arm (IK + resetJointState per 1/30 s sub-step, real
physics for everything else). Grasps: a fixed constraint made on finger contact after closing.

Modules: `config` (SimConfig, SimRobotConfig), `camera`, `objects` (catalogue), `shapes`/`urdf`
(URDF generation from primitives, cached), `panda`, `robot` (SimRobot), `views` (start poses),
`world` (SimWorld), `tasks` (TaskScene, success checks), `primitives` (grasp/place/pull/pour).
"""

from langservo.sim.camera import CameraConfig
from langservo.sim.config import SimConfig, SimRobotConfig
from langservo.sim.objects import Catalogue, ObjectSpec, PartSpec, catalogue
from langservo.sim.robot import Pose, SimRobot
from langservo.sim.world import Observation, Referent, SceneObject, SimWorld

__all__ = [
    "CameraConfig",
    "Catalogue",
    "ObjectSpec",
    "Observation",
    "PartSpec",
    "Pose",
    "Referent",
    "SceneObject",
    "SimConfig",
    "SimRobot",
    "SimRobotConfig",
    "SimWorld",
    "catalogue",
]
