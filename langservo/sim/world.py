"""SimWorld: PyBullet (DIRECT, TinyRenderer) tabletop with the Panda, catalogue objects, camera.

World frame: the table top is the plane z = 0, the robot base at the origin facing +x; objects are
placed in front of it (x 0.35..0.7 m). See `langservo.sim` for the public API.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
import pybullet as pb

from langservo.sim import panda
from langservo.sim.camera import CameraConfig, depth_from_buffer, projection_matrix, view_matrix
from langservo.sim.config import SimConfig
from langservo.sim.objects import ObjectSpec, PartSpec, catalogue
from langservo.sim.physics import Physics, joint_info
from langservo.sim.pose import Pose
from langservo.sim.robot import SimRobot
from langservo.sim.urdf import build_urdf, default_cache_dir, write_cached

ReferentKind = Literal["object", "part"]

WORKSPACE_X = (0.38, 0.68)
WORKSPACE_Y = (-0.25, 0.25)
PARTICLE_RADIUS = 0.0055


@dataclass
class Observation:
    """One camera frame. rgb (H,W,3) uint8; depth (H,W) float32 m along the optical axis;
    seg (H,W) int32: objectId + ((linkIndex+1) << 24), -1 background; camera: the camera pose."""

    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    camera: Pose | None = None


@dataclass(frozen=True)
class Referent:
    """Something a phrase refers to in a frame: phrase (the canonical one), all phrases that name
    it unambiguously in the scene, its ground-truth mask (H,W) bool, kind, catalogue name."""

    phrase: str
    phrases: tuple[str, ...]
    mask: np.ndarray
    kind: ReferentKind
    name: str


@dataclass
class SceneObject:
    """A catalogue object loaded in the world."""

    spec: ObjectSpec
    body: int
    links: dict[str, int]  # link name -> PyBullet link index (-1 = base)
    role: str = "distractor"  # "target", "carried", "container", "distractor"
    particles: list[int] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.spec.name

    def link_index(self, part: PartSpec | str | None) -> int:
        """Link index of a part (by PartSpec or part name); None -> base (-1)."""
        if part is None:
            return -1
        p = self.spec.part(part) if isinstance(part, str) else part
        return self.links[p.link]

    def seg_value(self, link: int) -> int:
        return self.body + ((link + 1) << 24)


class SimWorld:
    """The simulated tabletop. Create once, then set up each episode with `langservo.sim.tasks.reset_task`
    (a suite row) or `langservo.sim.random_scenes.reset_random_scene` (training data)."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.camera: CameraConfig = self.config.camera_config
        self.physics = Physics(pb.connect(pb.DIRECT), self.config.time_step)
        self._cache = Path(self.config.cache_dir) if self.config.cache_dir else default_cache_dir()
        self._urdf_paths: dict[str, Path] = {}
        cid = self.client
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(self.config.time_step, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=cid)
        self.table = self._make_table()
        self.physics.static_bodies.add(self.table)
        robot_urdf = panda.panda_urdf(self._cache, self.config.render_arm)
        body = pb.loadURDF(str(robot_urdf), [0, 0, 0], useFixedBase=True,
                           flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        for j in range(-1, pb.getNumJoints(body, physicsClientId=cid)):
            pb.changeDynamics(body, j, lateralFriction=1.5, physicsClientId=cid)
            # The arm follows IK kinematically; contacts with the (static) table would only push it
            # off its commanded pose, so the robot does not collide with the table.
            pb.setCollisionFilterPair(body, self.table, j, -1, 0, physicsClientId=cid)
        self.robot = SimRobot(self.physics, body, self.config.robot, self.camera, self._camera_rgb)
        self.objects: list[SceneObject] = []
        self._proj = projection_matrix(self.camera)
        self._rays: tuple[np.ndarray, np.ndarray] | None = None
        # Lit colour of the table top (TinyRenderer's ambient + diffuse for an upward face).
        self._table_rgb = np.zeros(3, np.uint8)
        self.set_table_color(None)

    # --- lifecycle ------------------------------------------------------------------------------

    @property
    def client(self) -> int:
        """The PyBullet client id (-1 once closed)."""
        return self.physics.client

    @property
    def static_bodies(self) -> set[int]:
        """Bodies that never move (the table)."""
        return self.physics.static_bodies

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.physics.client = -1

    def __enter__(self) -> "SimWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_table_color(self, rgb: Sequence[float] | None = None) -> None:
        """Paint the table top ``rgb`` (3 floats in [0, 1]; None: the configured colour), e.g. to vary the
        background of rendered training data. Takes effect from the next observation."""
        rgba = list(self.config.table_rgba) if rgb is None else [*map(float, rgb), 1.0]
        if len(rgba) != 4 or not all(0.0 <= c <= 1.0 for c in rgba):
            raise ValueError(f"table colour must be 3 values in [0, 1], got {rgb}")
        self._table_rgb = np.clip(np.array(rgba[:3]) * 255 * 0.92, 0, 255).astype(np.uint8)
        if not self.config.analytic_table:
            pb.changeVisualShape(self.table, -1, rgbaColor=rgba, physicsClientId=self.client)

    def _make_table(self) -> int:
        half = [0.75, 0.8, 0.03]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        # With the analytic table the renderer must skip it: a fully transparent visual is not drawn
        # (a body without a visual shape would be drawn from its collision shape).
        rgba = [1.0, 1.0, 1.0, 0.0] if self.config.analytic_table else list(self.config.table_rgba)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client)
        body = pb.createMultiBody(0, col, vis, [0.55, 0, -half[2]], physicsClientId=self.client)
        self._table_extent = (0.55 - half[0], 0.55 + half[0], -half[1], half[1])
        pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=self.client)
        return body

    # --- time -----------------------------------------------------------------------------------

    def step_physics(self, n: int = 1) -> None:
        self.physics.step(n)

    @property
    def steps(self) -> int:
        """Physics steps taken since the world was made."""
        return self.physics.steps

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the world was made (physics steps x time step)."""
        return self.physics.sim_time

    def step_time(self, seconds: float) -> None:
        """Advance physics by `seconds` (fractions of a step carry over to the next call)."""
        self.physics.step_time(seconds)

    # --- objects --------------------------------------------------------------------------------

    def _urdf_for(self, spec: ObjectSpec) -> Path:
        if spec.name not in self._urdf_paths:
            self._urdf_paths[spec.name] = write_cached(build_urdf(spec.body), spec.body.name, self._cache)
        return self._urdf_paths[spec.name]

    def clear_objects(self) -> None:
        """Remove every catalogue object and particle; release the gripper."""
        self.robot.release()
        for obj in self.objects:
            for p in obj.particles:
                pb.removeBody(p, physicsClientId=self.client)
            pb.removeBody(obj.body, physicsClientId=self.client)
        self.objects = []

    def add_object(self, name: str, xy: Sequence[float], yaw: float = 0.0, role: str = "distractor",
                   z: float = 0.0) -> SceneObject:
        """Load catalogue object `name` with its bottom at height z (m) above the table."""
        spec = catalogue().get(name)
        quat = pb.getQuaternionFromEuler([0, 0, yaw])
        body = pb.loadURDF(str(self._urdf_for(spec)), [float(xy[0]), float(xy[1]), z + 0.001], quat,
                           useFixedBase=spec.fixed_base, physicsClientId=self.client)
        links = {pb.getBodyInfo(body, physicsClientId=self.client)[0].decode(): -1}
        for j in range(pb.getNumJoints(body, physicsClientId=self.client)):
            info = joint_info(self.client, body, j)
            links[info.link_name.decode()] = j
            if info.type != pb.JOINT_FIXED:
                # Free joints (doors, drawer): no default velocity motor, only URDF damping/friction.
                pb.setJointMotorControl2(body, j, pb.VELOCITY_CONTROL, force=0.02, physicsClientId=self.client)
        obj = SceneObject(spec, body, links, role)
        if spec.particles:
            obj.particles = self._fill_particles(obj)
        self.objects.append(obj)
        return obj

    def _fill_particles(self, obj: SceneObject) -> list[int]:
        """Small spheres stacked inside a container (the pepper bottle's pepper)."""
        pos, orn = pb.getBasePositionAndOrientation(obj.body, physicsClientId=self.client)
        r = PARTICLE_RADIUS
        col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=self.client)
        vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=r, rgbaColor=[0.1, 0.08, 0.05, 1],
                                   physicsClientId=self.client)
        out = []
        ring = [(0.0, 0.0), (0.011, 0.0), (-0.011, 0.0), (0.0, 0.011), (0.0, -0.011)]
        for k in range(obj.spec.particles):
            dx, dy = ring[k % len(ring)]
            z = pos[2] + 0.012 + (k // len(ring)) * 2.1 * r
            b = pb.createMultiBody(0.002, col, vis, [pos[0] + dx, pos[1] + dy, z], physicsClientId=self.client)
            # Swept-sphere CCD: small fast spheres would otherwise tunnel through thin walls.
            pb.changeDynamics(b, -1, lateralFriction=0.6, restitution=0.0, rollingFriction=0.002,
                              ccdSweptSphereRadius=0.8 * r, physicsClientId=self.client)
            out.append(b)
        return out

    def settle(self, steps: int | None = None) -> None:
        self.step_physics(self.config.settle_steps if steps is None else steps)

    def place_random(self, rng: np.random.Generator, names: Sequence[str], roles: Sequence[str] | None = None,
                     keep: Sequence[SceneObject] = (), tries: int = 60) -> list[SceneObject]:
        """Drop `names` at random non-overlapping table positions (random yaw); skips ones that do not fit."""
        roles = list(roles) if roles is not None else ["distractor"] * len(names)
        placed = [(np.array(pb.getBasePositionAndOrientation(o.body, physicsClientId=self.client)[0][:2]),
                   o.spec.radius) for o in keep]
        out = []
        for name, role in zip(names, roles):
            spec = catalogue().get(name)
            for _ in range(tries):
                xy = np.array([rng.uniform(*WORKSPACE_X), rng.uniform(*WORKSPACE_Y)])
                if all(np.linalg.norm(xy - q) > spec.radius + r + 0.01 for q, r in placed):
                    out.append(self.add_object(name, xy, float(rng.uniform(-math.pi, math.pi)), role))
                    placed.append((xy, spec.radius))
                    break
        return out

    def find(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise LookupError(f"object {name!r} is not in the scene; present: {[o.name for o in self.objects]}")

    # --- rendering ------------------------------------------------------------------------------

    def _camera_rgb(self) -> np.ndarray:
        return self.observe().rgb

    def observe(self) -> Observation:
        """Render the eye-in-hand camera (TinyRenderer) with link-index segmentation."""
        cam = self.robot.camera_pose()
        w, h = self.camera.width, self.camera.height
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            w, h, view_matrix(cam.R, cam.t), self._proj, renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, shadow=int(self.config.shadows),
            physicsClientId=self.client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        depth = depth_from_buffer(np.asarray(zbuf, dtype=np.float32).reshape(h, w), self.camera)
        seg = np.asarray(seg, dtype=np.int32).reshape(h, w)
        if self.config.analytic_table:
            self._composite_table(cam, rgb, depth, seg)
        return Observation(rgb, depth, seg, cam)

    def _composite_table(self, cam: Pose, rgb: np.ndarray, depth: np.ndarray, seg: np.ndarray) -> None:
        """Draw the table top (plane z = 0) by ray casting, in place, behind what was rendered.

        TinyRenderer's cost is per covered pixel; the table covers most of every frame, so drawing
        it analytically (flat colour, exact depth and segmentation) halves the render time.
        """
        if self._rays is None:
            cfg = self.camera
            f = cfg.focal_px
            u = ((np.arange(cfg.width) + 0.5 - cfg.width / 2) / f).astype(np.float32)
            v = ((np.arange(cfg.height) + 0.5 - cfg.height / 2) / f).astype(np.float32)
            self._rays = tuple(np.meshgrid(u, v))  # camera-frame ray (u, v, 1): depth = ray scale
        uu, vv = self._rays
        R = cam.R.astype(np.float32)
        # Element-wise (no BLAS call: a threaded matmul on a busy machine costs more than this).
        dz = R[2, 0] * uu + R[2, 1] * vv + R[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.float32(-cam.t[2]) / dz
        x = np.float32(cam.t[0]) + s * (R[0, 0] * uu + R[0, 1] * vv + R[0, 2])
        y = np.float32(cam.t[1]) + s * (R[1, 0] * uu + R[1, 1] * vv + R[1, 2])
        x0, x1, y0, y1 = self._table_extent
        hit = (dz < 0) & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (s < self.camera.far)
        hit &= (seg < 0) | (depth > s)
        rgb[hit] = self._table_rgb
        depth[hit] = s[hit]
        seg[hit] = self.table

    # --- phrases and masks ----------------------------------------------------------------------

    def phrase_index(self) -> dict[str, list[tuple[SceneObject, PartSpec | None]]]:
        """Every phrase of the scene's objects/parts -> the things it names (more than one = ambiguous)."""
        index: dict[str, list[tuple[SceneObject, PartSpec | None]]] = {}
        for obj in self.objects:
            for ph in obj.spec.phrases:
                index.setdefault(ph, []).append((obj, None))
            for part in obj.spec.parts:
                for ph in part.phrases:
                    index.setdefault(ph, []).append((obj, part))
        return index

    @staticmethod
    def _mask(obj: SceneObject, part: PartSpec | None, seg: np.ndarray) -> np.ndarray:
        if part is None:
            return (seg >= 0) & ((seg & 0xFFFFFF) == obj.body)
        return seg == obj.seg_value(obj.link_index(part))

    def resolve(self, phrase: str) -> tuple[SceneObject, PartSpec | None]:
        """The scene object (and part) a phrase names; clear errors for unknown/absent/ambiguous."""
        key = phrase.strip().lower()
        if not key.startswith("the "):
            key = "the " + key
        hits = self.phrase_index().get(key, [])
        if not hits:
            if key in catalogue().all_phrases():
                raise LookupError(f"{phrase!r} names nothing in the current scene (objects: "
                                  f"{[o.name for o in self.objects]})")
            raise KeyError(f"unknown phrase {phrase!r}: not in the object catalogue (see "
                           "langservo.sim.objects.catalogue().all_phrases())")
        if len(hits) > 1:
            names = [o.name + (f"/{p.name}" if p else "") for o, p in hits]
            raise LookupError(f"phrase {phrase!r} is ambiguous in this scene: {names}")
        return hits[0]

    def mask_for(self, phrase: str, obs: Observation) -> np.ndarray:
        """Ground-truth mask (H,W) bool of what `phrase` refers to (all False when out of view)."""
        obj, part = self.resolve(phrase)
        return self._mask(obj, part, obs.seg)

    def referents(self, obs: Observation, min_pixels: int = 1) -> list[Referent]:
        """Visible objects and parts with the phrases that name them unambiguously in this scene."""
        index = self.phrase_index()
        out: list[Referent] = []
        for obj in self.objects:
            things: list[tuple[PartSpec | None, tuple[str, ...], ReferentKind, str]] = [
                (None, obj.spec.phrases, "object", obj.name)]
            things += [(p, p.phrases, "part", p.name) for p in obj.spec.parts]
            for part, phrases, kind, name in things:
                unique = tuple(ph for ph in phrases if len(index[ph]) == 1)
                if not unique:
                    continue
                mask = self._mask(obj, part, obs.seg)
                if int(mask.sum()) >= min_pixels:
                    out.append(Referent(unique[0], unique, mask, kind, name))
        return out
