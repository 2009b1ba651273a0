"""The Franka Panda from `pybullet_data`, loaded with the links the eye-in-hand camera never sees
stripped of their visual meshes (rendering them costs most of a TinyRenderer frame).

Collision shapes, joints and masses are unchanged, so kinematics and contacts are the original
model's.
"""

from __future__ import annotations

import re
from pathlib import Path

import pybullet_data

from langservo.sim.urdf import write_cached

ARM_JOINTS: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS: tuple[int, ...] = (9, 10)
HAND_LINK = 8  # panda_hand: z along the fingers, fingers close along y
LEFT_FINGER, RIGHT_FINGER = 9, 10
FINGER_OPEN = 0.04  # m per finger
HOME_Q: tuple[float, ...] = (0.0, -0.6, 0.0, -2.3, 0.0, 1.7, 0.785)
# Joint limits of the arm (rad), from the URDF.
Q_LOWER = (-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671)
Q_UPPER = (2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671)
HIDDEN_LINKS = tuple(f"panda_link{i}" for i in range(8))


def panda_urdf(cache_dir: Path | None, render_arm: bool) -> Path:
    """Path of the Panda URDF to load: the original, or a cached copy without arm visuals."""
    root = Path(pybullet_data.getDataPath()) / "franka_panda"
    original = root / "panda.urdf"
    text = original.read_text(encoding="utf-8")
    text = text.replace("package://meshes/", f"{root.as_posix()}/meshes/")
    if not render_arm:
        for name in HIDDEN_LINKS:
            pattern = re.compile(rf'(<link name="{name}">.*?</link>)', re.S)
            text = pattern.sub(lambda m: re.sub(r"<visual>.*?</visual>", "", m.group(1), flags=re.S), text)
    return write_cached(text, "panda_visible" if render_arm else "panda_hand_only", cache_dir)
