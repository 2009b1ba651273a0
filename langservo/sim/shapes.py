"""Shape families: small builders that turn a few numbers into `urdf.Link`s.

Each builder returns links whose base frame sits on the table plane (z = 0 at the object's
bottom, object centred on the origin in x, y), so the world can drop any object at (x, y, table).
Elongated objects lie along the local x axis.
"""

from __future__ import annotations

import math

from langservo.sim.urdf import RGBA, Link, Shape

HALF_PI = math.pi / 2


def sphere(name: str, rgba: RGBA, radius: float, mass: float = 0.1, extra: tuple[Shape, ...] = ()) -> list[Link]:
    """A ball resting on the table (fruit, tennis ball); `extra` adds stems/leaves."""
    return [Link(name, (Shape("sphere", (radius,), (0, 0, radius)),) + extra, rgba, mass)]


def lying_capsule(name: str, rgba: RGBA, radius: float, length: float, mass: float = 0.1,
                  extra: tuple[Shape, ...] = ()) -> list[Link]:
    """A capsule lying along x (lemon, carrot, pepper bodies); `length` is the cylindrical part."""
    body = Shape("capsule", (radius, length), (0, 0, radius), (0, HALF_PI, 0))
    return [Link(name, (body,) + extra, rgba, mass)]


def standing_cylinder(name: str, rgba: RGBA, radius: float, height: float, mass: float = 0.2,
                      extra: tuple[Shape, ...] = ()) -> list[Link]:
    """An upright cylinder (can, medicine bottle body)."""
    return [Link(name, (Shape("cylinder", (radius, height), (0, 0, height / 2)),) + extra, rgba, mass)]


def bottle(name: str, rgba: RGBA, radius: float, height: float, neck_radius: float, neck: float,
           cap_rgba: RGBA, mass: float = 0.3) -> list[Link]:
    """An upright bottle: body, neck and cap as one link (phrases name the whole bottle)."""
    shapes = (
        Shape("cylinder", (radius, height), (0, 0, height / 2)),
        Shape("cylinder", (neck_radius, neck), (0, 0, height + neck / 2)),
        Shape("cylinder", (neck_radius * 1.15, 0.02), (0, 0, height + neck + 0.01), rgba=cap_rgba),
    )
    return [Link(name, shapes, rgba, mass)]


def spray_bottle(name: str, rgba: RGBA, head_rgba: RGBA) -> list[Link]:
    """A spray bottle: flat-ish box body, neck, trigger head."""
    shapes = (
        Shape("box", (0.06, 0.09, 0.17), (0, 0, 0.085)),
        Shape("cylinder", (0.016, 0.03), (0, 0, 0.185)),
        Shape("box", (0.04, 0.07, 0.04), (0, 0.01, 0.22), rgba=head_rgba),
    )
    return [Link(name, shapes, rgba, 0.3)]


def pen(name: str, rgba: RGBA, body_rgba: RGBA = (0.95, 0.95, 0.95, 1.0), length: float = 0.14,
        radius: float = 0.009) -> list[Link]:
    """A marker pen lying along x: white barrel, coloured cap and end (the colour names the pen)."""
    shapes = (
        Shape("cylinder", (radius, length * 0.7), (-length * 0.15, 0, radius), (0, HALF_PI, 0), rgba=body_rgba),
        Shape("cylinder", (radius * 1.1, length * 0.3), (length * 0.35, 0, radius * 1.1), (0, HALF_PI, 0)),
        Shape("cylinder", (radius * 0.9, 0.012), (-length * 0.5 - 0.006, 0, radius), (0, HALF_PI, 0)),
    )
    return [Link(name, shapes, rgba, 0.03)]


def round_wall(radius: float, height: float, thickness: float, z0: float, segments: int,
               rgba: RGBA | None = None) -> tuple[Shape, ...]:
    """A ring of boxes approximating a cylindrical wall (containers are hollow this way)."""
    width = 2 * (radius + thickness / 2) * math.tan(math.pi / segments) + 0.002
    out = []
    for k in range(segments):
        a = 2 * math.pi * k / segments
        out.append(Shape("box", (thickness, width, height),
                         (radius * math.cos(a), radius * math.sin(a), z0 + height / 2), (0, 0, a), rgba=rgba))
    return tuple(out)


def round_container(name: str, rgba: RGBA, radius: float, height: float, thickness: float = 0.006,
                    segments: int = 12, mass: float = 0.3, bottom_rgba: RGBA | None = None,
                    extra: tuple[Shape, ...] = ()) -> list[Link]:
    """An open round container (bowl, bucket, cups): disc bottom + ring wall."""
    bottom = Shape("cylinder", (radius, thickness), (0, 0, thickness / 2), rgba=bottom_rgba)
    wall = round_wall(radius, height - thickness, thickness, thickness, segments)
    return [Link(name, (bottom,) + wall + extra, rgba, mass)]


def rect_container(name: str, rgba: RGBA, size: tuple[float, float, float], thickness: float = 0.006,
                   mass: float = 0.4, bottom_rgba: RGBA | None = None) -> list[Link]:
    """An open box (basket, eyeglass box): bottom + 4 walls, size = outer (x, y, z)."""
    sx, sy, sz = size
    t = thickness
    h = sz - t
    shapes = (
        Shape("box", (sx, sy, t), (0, 0, t / 2), rgba=bottom_rgba),
        Shape("box", (t, sy, h), (sx / 2 - t / 2, 0, t + h / 2)),
        Shape("box", (t, sy, h), (-sx / 2 + t / 2, 0, t + h / 2)),
        Shape("box", (sx - 2 * t, t, h), (0, sy / 2 - t / 2, t + h / 2)),
        Shape("box", (sx - 2 * t, t, h), (0, -sy / 2 + t / 2, t + h / 2)),
    )
    return [Link(name, shapes, rgba, mass)]


def plate(name: str, rgba: RGBA, radius: float = 0.11, mass: float = 0.4) -> list[Link]:
    """A flat plate with a low rim (particles and fruit stay on it)."""
    base = Shape("cylinder", (radius, 0.008), (0, 0, 0.004))
    rim = round_wall(radius, 0.014, 0.008, 0.004, 16)
    return [Link(name, (base,) + rim, rgba, mass)]


def mug(name: str, rgba: RGBA, radius: float = 0.042, height: float = 0.095) -> list[Link]:
    """A mug: round container with a side handle (all one link)."""
    handle = (
        Shape("box", (0.03, 0.012, 0.012), (radius + 0.015, 0, height * 0.8)),
        Shape("box", (0.03, 0.012, 0.012), (radius + 0.015, 0, height * 0.25)),
        Shape("box", (0.012, 0.012, height * 0.55 + 0.012), (radius + 0.03, 0, height * 0.525)),
    )
    return round_container(name, rgba, radius, height, 0.006, 12, 0.3, extra=handle)


def tool(handle_name: str, head_name: str, handle_rgba: RGBA, head_rgba: RGBA, handle: Shape,
         head: tuple[Shape, ...], handle_mass: float = 0.1, head_mass: float = 0.1) -> list[Link]:
    """A tool lying along x: the handle is the base link, the head/blade a fixed child link.

    Parts are separate links so that the renderer's link-index segmentation gives their masks.
    """
    return [
        Link(handle_name, (handle,), handle_rgba, handle_mass),
        Link(head_name, head, head_rgba, head_mass, parent=handle_name),
    ]
