"""Robot-free kinematic test plants implementing `langservo.robot.Robot`.

- `FreeFlyingCameraPlant`: a pinhole camera on a 6-DoF free-flying body, commanded by its velocity
  screw in the camera frame (`control_space == "cartesian"`).
- `PlanarArmPlant`: a 3R planar arm with a downward-looking eye-in-hand camera (joint space).
- `LinearPlant`: e = e0 + J (q - q0) (+ drift t), for Jacobian-estimation and failure tests.
- `point_errors_measure`: the classical four-point task on a camera plant, e = pixels - goal pixels.

The camera plants look at 3-D points; `observe()` returns their projections with optional Gaussian
pixel noise, or None for a dropped frame or a point out of view; `last_miss` then says which
("dropped", "behind" the camera, or "left_view"). `segment_measure` /
`segment_ibvs_measure` turn two of the points into p2p + par errors (see `segment.py`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from langservo.control.camera import CameraIntrinsics, se3_exp
from langservo.control.interaction import pixel_points_interaction_matrix
from langservo.control.segment import DEFAULT_REFERENCE, segment_error_jacobian, segment_errors

# Camera looking straight down (world z up): camera x = world x, camera y = world -y, camera z = -z.
LOOK_DOWN = np.diag([1.0, -1.0, -1.0])


class _CommandLog:
    """Records every (velocity, duration) command, so tests can check the limits."""

    def __init__(self, dof: int, velocity_limits: np.ndarray) -> None:
        self._dof = dof
        self._limits = np.asarray(velocity_limits, dtype=float)
        if self._limits.shape != (dof,) or np.any(self._limits <= 0):
            raise ValueError(f"velocity_limits must be {dof} positive numbers, got {self._limits.tolist()}")
        self.commands: list[tuple[np.ndarray, float]] = []
        self.time = 0.0
        self.gripper_closed = False

    def _check(self, velocity: np.ndarray, duration: float) -> np.ndarray:
        v = np.asarray(velocity, dtype=float).reshape(-1)
        if v.shape != (self._dof,):
            raise ValueError(f"velocity has {v.size} components, robot has dof={self._dof}")
        if not np.all(np.isfinite(v)) or duration < 0:
            raise ValueError(f"bad command velocity={v.tolist()} duration={duration}")
        self.commands.append((v.copy(), float(duration)))
        self.time += float(duration)
        return v

    @property
    def dof(self) -> int:
        return self._dof

    def velocity_limits(self) -> np.ndarray:
        return self._limits.copy()

    def stop(self) -> None:
        pass

    def open_gripper(self) -> None:
        self.gripper_closed = False

    def close_gripper(self) -> None:
        self.gripper_closed = True


class _CameraPlant(_CommandLog):
    """Shared pinhole observation model. Subclasses provide `camera_pose()`."""

    def __init__(self, dof: int, velocity_limits: np.ndarray, intrinsics: CameraIntrinsics,
                 points_world: np.ndarray, noise_px: float, drop_rate: float,
                 rng: np.random.Generator | None) -> None:
        super().__init__(dof, velocity_limits)
        self.intrinsics = intrinsics
        self.points_world = np.asarray(points_world, dtype=float).reshape(-1, 3)
        if noise_px < 0 or not 0 <= drop_rate < 1:
            raise ValueError("need noise_px >= 0 and 0 <= drop_rate < 1")
        self.noise_px = float(noise_px)
        self.drop_rate = float(drop_rate)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.last_miss: str | None = None  # why the last observe() returned None (None: it did not)

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t): camera-to-world rotation (3, 3) and camera position (3,) in the world."""
        raise NotImplementedError

    def points_camera(self) -> np.ndarray:
        """(P, 3) the scene points in the camera frame."""
        rot, t = self.camera_pose()
        return (self.points_world - t) @ rot

    def true_projections(self) -> np.ndarray | None:
        """(P, 2) noise-free pixels, or None when a point is behind the camera or out of view."""
        pc = self.points_camera()
        if np.any(pc[:, 2] <= 1e-6):
            return None
        px = self.intrinsics.project(pc)
        return px if bool(np.all(self.intrinsics.in_view(px))) else None

    def miss_reason(self) -> str | None:
        """Why the points cannot be seen from here: "behind" the camera, "left_view", or None (visible)."""
        pc = self.points_camera()
        if np.any(pc[:, 2] <= 1e-6):
            return "behind"
        return None if bool(np.all(self.intrinsics.in_view(self.intrinsics.project(pc)))) else "left_view"

    def observe(self) -> np.ndarray | None:
        """(P, 2) projections with noise; None for a dropped frame or a point out of view (see `last_miss`)."""
        self.last_miss = None
        if self.drop_rate > 0 and self.rng.random() < self.drop_rate:
            self.last_miss = "dropped"
            return None
        px = self.true_projections()
        if px is None:
            self.last_miss = self.miss_reason()
            return None
        if self.noise_px > 0:
            px = px + self.rng.normal(0.0, self.noise_px, size=px.shape)
        return px

    def camera_image(self) -> np.ndarray:
        """(H, W, 3) uint8: grey background with the visible points drawn as 5x5 white squares."""
        h, w = self.intrinsics.height, self.intrinsics.width
        img = np.full((h, w, 3), 64, dtype=np.uint8)
        pc = self.points_camera()
        for (x, y, z) in pc:
            if z <= 1e-6:
                continue
            u = int(round(self.intrinsics.fx * x / z + self.intrinsics.cx))
            v = int(round(self.intrinsics.fy * y / z + self.intrinsics.cy))
            img[max(0, v - 2):max(0, v + 3), max(0, u - 2):max(0, u + 3)] = 255
        return img


class FreeFlyingCameraPlant(_CameraPlant):
    """Pinhole camera on a free-flying body; velocity screw (v, w) in the camera frame, m/s and rad/s."""

    def __init__(self, intrinsics: CameraIntrinsics, points_world: np.ndarray,
                 rotation: np.ndarray | None = None, position: np.ndarray | None = None,
                 velocity_limits: Sequence[float] = (0.5, 0.5, 0.5, 1.0, 1.0, 1.0),
                 noise_px: float = 0.0, drop_rate: float = 0.0, rng: np.random.Generator | None = None) -> None:
        super().__init__(6, np.asarray(velocity_limits, dtype=float), intrinsics, points_world, noise_px,
                         drop_rate, rng)
        self._rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float).copy()
        self._pos = np.zeros(3) if position is None else np.asarray(position, dtype=float).copy()
        self._q = np.zeros(6)

    control_space = "cartesian"
    axis_names = ("vx", "vy", "vz", "wx", "wy", "wz")

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self._rot.copy(), self._pos.copy()

    def positions(self) -> np.ndarray:
        return self._q.copy()

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        v = self._check(velocity, duration)
        d_rot, d_pos = se3_exp(v * duration)
        self._pos = self._pos + self._rot @ d_pos
        self._rot = self._rot @ d_rot
        self._q = self._q + v * duration


class PlanarArmPlant(_CameraPlant):
    """3R planar arm in the world x-y plane at `height`, camera at the end effector looking down.

    Joint space: q (3,) rad (default start well away from the stretched-arm singularity q2 = 0).
    The end effector sits at the tip of the links; the camera's x axis is the
    last link's direction, so joint motion translates and rotates the image (a nonlinear J(q)).
    """

    def __init__(self, intrinsics: CameraIntrinsics, points_world: np.ndarray, q0: Sequence[float] = (0.0, 1.6, -1.0),
                 link_lengths: Sequence[float] = (0.35, 0.30, 0.10), height: float = 0.45,
                 velocity_limits: Sequence[float] = (1.0, 1.0, 1.5),
                 noise_px: float = 0.0, drop_rate: float = 0.0, rng: np.random.Generator | None = None) -> None:
        super().__init__(3, np.asarray(velocity_limits, dtype=float), intrinsics, points_world, noise_px,
                         drop_rate, rng)
        self.link_lengths = np.asarray(link_lengths, dtype=float)
        if self.link_lengths.shape != (3,) or height <= 0:
            raise ValueError("PlanarArmPlant needs 3 link lengths and a positive height")
        self.height = float(height)
        self._q = np.asarray(q0, dtype=float).copy()

    control_space = "joint"
    axis_names = ("joint1", "joint2", "joint3")

    def camera_pose_for(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera (R, t) for joint angles q."""
        angles = np.cumsum(q)
        x = float(self.link_lengths @ np.cos(angles))
        y = float(self.link_lengths @ np.sin(angles))
        yaw = float(angles[-1])
        c, s = np.cos(yaw), np.sin(yaw)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return rz @ LOOK_DOWN, np.array([x, y, self.height])

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.camera_pose_for(self._q)

    def positions(self) -> np.ndarray:
        return self._q.copy()

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        v = self._check(velocity, duration)
        self._q = self._q + v * duration


class LinearPlant(_CommandLog):
    """Linear visuomotor plant e(q, t) = e0 + J (q - q0) + drift t; measure() adds optional noise."""

    def __init__(self, jacobian: np.ndarray, error0: np.ndarray, velocity_limits: Sequence[float] | None = None,
                 drift: np.ndarray | None = None, noise: float = 0.0, rng: np.random.Generator | None = None) -> None:
        self.jacobian = np.asarray(jacobian, dtype=float)
        m, n = self.jacobian.shape
        super().__init__(n, np.ones(n) if velocity_limits is None else np.asarray(velocity_limits, dtype=float))
        self.error0 = np.asarray(error0, dtype=float).reshape(m)
        self.drift = np.zeros(m) if drift is None else np.asarray(drift, dtype=float).reshape(m)
        self.noise = float(noise)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._q = np.zeros(n)

    control_space = "joint"

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(f"q{i}" for i in range(self.dof))

    def positions(self) -> np.ndarray:
        return self._q.copy()

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        v = self._check(velocity, duration)
        self._q = self._q + v * duration

    def error(self) -> np.ndarray:
        """Noise-free error (M,)."""
        return self.error0 + self.jacobian @ self._q + self.drift * self.time

    def measure(self) -> np.ndarray:
        e = self.error()
        return e + self.rng.normal(0.0, self.noise, size=e.shape) if self.noise > 0 else e

    def camera_image(self) -> np.ndarray:
        return np.zeros((8, 8, 3), dtype=np.uint8)


def default_goal(intrinsics: CameraIntrinsics) -> np.ndarray:
    """The paper's heuristic gripper point f1 = (W/2, 4H/5)."""
    return np.array([intrinsics.width / 2.0, 4.0 * intrinsics.height / 5.0])


def segment_measure(plant: _CameraPlant, goal: np.ndarray | None = None, indices: tuple[int, int] = (0, 1),
                    reference: np.ndarray = DEFAULT_REFERENCE) -> Callable[[], np.ndarray | None]:
    """measure() for the p2p + par task on the segment between points `indices`: (3,) or None."""
    target = default_goal(plant.intrinsics) if goal is None else np.asarray(goal, dtype=float)
    a, b = indices

    def measure() -> np.ndarray | None:
        px = plant.observe()
        return None if px is None else segment_errors(px[a], px[b], target, reference)

    return measure


def segment_ibvs_measure(plant: _CameraPlant, goal: np.ndarray | None = None, indices: tuple[int, int] = (0, 1),
                         reference: np.ndarray = DEFAULT_REFERENCE
                         ) -> Callable[[], tuple[np.ndarray, np.ndarray] | None]:
    """measure() for the calibrated baseline: (error (3,), interaction matrix (3, 6)) or None.

    The interaction matrix chains the segment error's derivative w.r.t. the endpoint pixels with the
    endpoints' point interaction matrices (known intrinsics, true current depths).
    """
    target = default_goal(plant.intrinsics) if goal is None else np.asarray(goal, dtype=float)
    a, b = indices

    def measure() -> tuple[np.ndarray, np.ndarray] | None:
        px = plant.observe()
        if px is None:
            return None
        depths = plant.points_camera()[[a, b], 2]
        points = np.stack([px[a], px[b]])
        lp = pixel_points_interaction_matrix(points, depths, plant.intrinsics)
        return segment_errors(px[a], px[b], target, reference), segment_error_jacobian(px[a], px[b], reference) @ lp

    return measure


def point_errors_measure(plant: _CameraPlant, goal_px: np.ndarray) -> Callable[[], np.ndarray | None]:
    """measure() for the four-point (any P-point) task: (2P,) pixel errors (u1, v1, u2, ...) - goal, or None."""
    goal = np.asarray(goal_px, dtype=float).reshape(-1)
    if goal.size != 2 * plant.points_world.shape[0]:
        raise ValueError(f"goal_px has {goal.size} numbers; give (u, v) for each of the "
                         f"{plant.points_world.shape[0]} points")

    def measure() -> np.ndarray | None:
        px = plant.observe()
        return None if px is None else px.reshape(-1) - goal

    return measure
