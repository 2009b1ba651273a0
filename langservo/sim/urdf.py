"""URDF text from primitive shapes, and a content-addressed cache folder to write it to.

The catalogue (`objects.py`) describes each object as links made of boxes, cylinders, spheres and
capsules; `build_urdf` turns one description into URDF text and `write_cached` stores it under a
cache folder by content hash (written atomically), so a world can load it with `loadURDF`.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Sequence

ShapeKind = Literal["box", "cylinder", "sphere", "capsule"]
JointKind = Literal["fixed", "revolute", "prismatic"]

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class Shape:
    """One primitive of a link, placed in the link frame.

    size: box -> full extents (x, y, z) m; cylinder/capsule -> (radius, length); sphere -> (radius,).
    Cylinders and capsules are along the local z axis (URDF convention); `rpy` rotates the shape.
    `visual=False` makes a collision-only shape; `collision=False` a visual-only one.
    """

    kind: ShapeKind
    size: tuple[float, ...]
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    rgba: RGBA | None = None  # None: the link's colour
    visual: bool = True
    collision: bool = True

    def __post_init__(self) -> None:
        need = {"box": 3, "cylinder": 2, "capsule": 2, "sphere": 1}[self.kind]
        if len(self.size) != need or min(self.size) <= 0:
            raise ValueError(f"{self.kind} needs {need} positive size values, got {self.size}")


@dataclass(frozen=True)
class Link:
    """A rigid link: shapes, mass (kg) and colour; joined to `parent` (None for the base)."""

    name: str
    shapes: tuple[Shape, ...]
    rgba: RGBA = (0.8, 0.8, 0.8, 1.0)
    mass: float = 0.1
    parent: str | None = None
    joint: JointKind = "fixed"
    joint_xyz: Vec3 = (0.0, 0.0, 0.0)  # joint origin in the parent link frame
    joint_axis: Vec3 = (0.0, 0.0, 1.0)
    limits: tuple[float, float] = (0.0, 0.0)  # rad or m, for revolute/prismatic
    damping: float = 0.5
    friction: float = 0.0  # joint friction
    lateral_friction: float = 1.0


@dataclass(frozen=True)
class Body:
    """A multi-link object: links[0] is the base."""

    name: str
    links: tuple[Link, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not self.links or self.links[0].parent is not None:
            raise ValueError(f"body {self.name!r}: the first link must be the base (parent=None)")
        names = [link.name for link in self.links]
        if len(set(names)) != len(names):
            raise ValueError(f"body {self.name!r}: duplicate link names {names}")
        for link in self.links[1:]:
            if link.parent not in names[: names.index(link.name)]:
                raise ValueError(f"body {self.name!r}: link {link.name!r} has unknown/later parent {link.parent!r}")


def _f(values: Sequence[float]) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _geometry(shape: Shape) -> str:
    if shape.kind == "box":
        return f'<box size="{_f(shape.size)}"/>'
    if shape.kind == "sphere":
        return f'<sphere radius="{shape.size[0]:.6g}"/>'
    return f'<{shape.kind} radius="{shape.size[0]:.6g}" length="{shape.size[1]:.6g}"/>'


def _link_xml(link: Link) -> str:
    parts = [f'  <link name="{link.name}">']
    parts.append(
        f'    <contact><lateral_friction value="{link.lateral_friction:.6g}"/>'
        '<rolling_friction value="0.001"/><spinning_friction value="0.001"/></contact>'
    )
    # Inertia: a small isotropic guess scaled by mass; the objects are small and light.
    inertia = max(link.mass, 1e-4) * 2e-3
    parts.append(
        f'    <inertial><origin xyz="{_f(link.shapes[0].xyz)}"/><mass value="{link.mass:.6g}"/>'
        f'<inertia ixx="{inertia:.3g}" iyy="{inertia:.3g}" izz="{inertia:.3g}" ixy="0" ixz="0" iyz="0"/></inertial>'
    )
    for i, shape in enumerate(link.shapes):
        origin = f'<origin xyz="{_f(shape.xyz)}" rpy="{_f(shape.rpy)}"/>'
        geom = _geometry(shape)
        if shape.visual:
            rgba = shape.rgba or link.rgba
            parts.append(
                f'    <visual>{origin}<geometry>{geom}</geometry>'
                f'<material name="{link.name}_m{i}"><color rgba="{_f(rgba)}"/></material></visual>'
            )
        if shape.collision:
            parts.append(f"    <collision>{origin}<geometry>{geom}</geometry></collision>")
    parts.append("  </link>")
    return "\n".join(parts)


def _joint_xml(link: Link) -> str:
    out = [f'  <joint name="{link.name}_joint" type="{link.joint}">']
    out.append(f'    <parent link="{link.parent}"/><child link="{link.name}"/>')
    out.append(f'    <origin xyz="{_f(link.joint_xyz)}" rpy="0 0 0"/>')
    if link.joint != "fixed":
        out.append(f'    <axis xyz="{_f(link.joint_axis)}"/>')
        out.append(
            f'    <limit lower="{link.limits[0]:.6g}" upper="{link.limits[1]:.6g}" effort="50" velocity="2"/>'
        )
        out.append(f'    <dynamics damping="{link.damping:.6g}" friction="{link.friction:.6g}"/>')
    out.append("  </joint>")
    return "\n".join(out)


def build_urdf(body: Body) -> str:
    """URDF text for `body` (links in order, then one joint per non-base link)."""
    lines = ['<?xml version="1.0"?>', f'<robot name="{body.name}">']
    lines += [_link_xml(link) for link in body.links]
    lines += [_joint_xml(link) for link in body.links[1:]]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def default_cache_dir() -> Path:
    """`$LANGSERVO_SIM_CACHE`, else a per-user folder in the system temp dir."""
    env = os.environ.get("LANGSERVO_SIM_CACHE")
    if env:
        return Path(env)
    return Path(tempfile.gettempdir()) / f"langservo-sim-{os.getuid() if hasattr(os, 'getuid') else 'u'}"


def write_cached(text: str, stem: str, cache_dir: Path | None = None, suffix: str = ".urdf") -> Path:
    """Write `text` to `<cache>/<stem>-<hash><suffix>` unless present; atomic (tmp + os.replace)."""
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha1(text.encode("utf-8")).hexdigest()[:12]
    path = folder / f"{stem}-{digest}{suffix}"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    return path
