"""The object catalogue: every target and container of the task table, plus distractors.

Each entry is data: a name, a colour word, referring phrases, a shape kind, which views suit it,
and its links (built from primitives by `shapes.py`). Parts that phrases refer to ("the handle of
the screwdriver", "the left closet handle") are separate links with their own phrases, so that
their ground-truth masks come straight from the renderer's link-index segmentation.

Phrases are lower case and start with "the". A phrase may be shared by several entries ("the
marker pen"); a scene only uses a phrase where it names exactly one thing (see `world.py`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from typing import Literal

from langservo.sim import shapes as S
from langservo.sim.urdf import RGBA, Body, Link, Shape

ShapeKind = Literal["round", "elongated", "upright", "container", "flat", "articulated"]
Role = Literal["item", "container", "fixture"]
View = Literal["top", "front"]

HALF_PI = math.pi / 2


@dataclass(frozen=True)
class PartSpec:
    """A link of an object that phrases refer to on its own."""

    link: str  # link name in the body; "" = the base link
    name: str
    phrases: tuple[str, ...]
    joint_range: tuple[float, float] | None = None  # for the opening joint of a door/drawer (rad or m)
    front_roll: float = 0.0  # camera roll for frontal start poses (a horizontal bar is grasped rolled 90 deg)


@dataclass(frozen=True)
class ObjectSpec:
    """One catalogue entry."""

    name: str
    colour: str
    phrases: tuple[str, ...]
    kind: ShapeKind
    role: Role
    links: tuple[Link, ...]
    views: tuple[View, ...] = ("top", "front")
    parts: tuple[PartSpec, ...] = ()
    grasp_part: str = ""  # part name the grasp primitive closes on ("" = the whole object)
    radius: float = 0.05  # footprint radius for placement (m)
    fixed_base: bool = False
    front_roll: float = 0.0  # camera roll (rad) for frontal views, e.g. to close across a horizontal bar
    particles: int = 0  # small spheres placed inside (the pepper bottle)
    distractor_ok: bool = True

    @property
    def body(self) -> Body:
        return Body(self.name.replace(" ", "_"), self.links)

    def part(self, name: str) -> PartSpec:
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(f"{self.name!r} has no part {name!r}; parts: {[p.name for p in self.parts]}")


def _rgb(r: float, g: float, b: float, a: float = 1.0) -> RGBA:
    return (r, g, b, a)


RED = _rgb(0.85, 0.1, 0.1)
GREEN = _rgb(0.15, 0.6, 0.2)
BLUE = _rgb(0.1, 0.25, 0.85)
BLACK = _rgb(0.08, 0.08, 0.08)
WHITE = _rgb(0.95, 0.95, 0.95)
YELLOW = _rgb(0.95, 0.85, 0.1)
ORANGE = _rgb(0.95, 0.5, 0.05)
BROWN = _rgb(0.45, 0.25, 0.1)
SILVER = _rgb(0.75, 0.76, 0.8)
METAL = _rgb(0.6, 0.62, 0.66)
WOOD = _rgb(0.7, 0.5, 0.3)
LEAF = _rgb(0.2, 0.5, 0.1)
CLEAR = _rgb(0.82, 0.9, 0.95, 0.35)  # alpha for renderers that blend; TinyRenderer draws it pale


def _ph(*names: str) -> tuple[str, ...]:
    return tuple(f"the {n}" for n in names)


def _item(name: str, colour: str, phrases: tuple[str, ...], kind: ShapeKind, links: list[Link], **kw) -> ObjectSpec:
    return ObjectSpec(name, colour, phrases, kind, "item", tuple(links), **kw)


def _container(name: str, colour: str, phrases: tuple[str, ...], links: list[Link], **kw) -> ObjectSpec:
    return ObjectSpec(name, colour, phrases, "container", "container", tuple(links), views=("top",), **kw)


def _stem(z: float) -> Shape:
    return Shape("cylinder", (0.003, 0.015), (0, 0, z), rgba=BROWN)


# Graspable items are at most ~6.5 cm across where the fingers close: the Panda's fingers open
# 7.2 cm between the pads, and the kinematic arm would shove anything wider.


def _fruits() -> list[ObjectSpec]:
    return [
        _item("apple", "red", _ph("apple", "red apple"), "round",
              S.sphere("apple", RED, 0.031, 0.15, (_stem(0.066),)), radius=0.045),
        _item("lemon", "yellow", _ph("lemon", "yellow lemon"), "round",
              S.lying_capsule("lemon", YELLOW, 0.027, 0.02, 0.1), radius=0.04),
        _item("red pepper", "red", _ph("red pepper", "red bell pepper", "pepper"), "round",
              S.sphere("red_pepper", _rgb(0.8, 0.05, 0.05), 0.031, 0.15,
                       (Shape("cylinder", (0.006, 0.02), (0, 0, 0.068), rgba=LEAF),)), radius=0.045),
        _item("carrot", "orange", _ph("carrot", "orange carrot"), "elongated",
              S.lying_capsule("carrot", ORANGE, 0.014, 0.12, 0.08,
                              (Shape("cylinder", (0.008, 0.04), (-0.09, 0, 0.014), (0, HALF_PI, 0), rgba=LEAF),)),
              views=("top",), radius=0.09),
        _item("banana", "yellow", _ph("banana", "yellow banana"), "elongated",
              [Link("banana", (
                  Shape("capsule", (0.017, 0.07), (0, 0.0, 0.017), (0, HALF_PI, 0)),
                  Shape("capsule", (0.016, 0.06), (0.06, 0.02, 0.017), (0, HALF_PI, 0.5)),
                  Shape("capsule", (0.016, 0.06), (-0.06, 0.02, 0.017), (0, HALF_PI, -0.5)),
              ), YELLOW, 0.12)], views=("top",), radius=0.1),
        _item("strawberry", "red", _ph("strawberry", "red strawberry"), "round",
              S.sphere("strawberry", _rgb(0.9, 0.08, 0.15), 0.02, 0.03,
                       (Shape("cylinder", (0.012, 0.006), (0, 0, 0.04), rgba=LEAF),)), radius=0.03),
        _item("tennis ball", "yellow", _ph("tennis ball", "yellow tennis ball", "ball"), "round",
              S.sphere("tennis_ball", _rgb(0.8, 0.95, 0.2), 0.031, 0.06), radius=0.04),
    ]


def _pens() -> list[ObjectSpec]:
    cols = {"red": RED, "blue": BLUE, "green": GREEN, "black": BLACK}
    return [
        _item(f"{c} marker pen", c, _ph(f"{c} marker pen", f"{c} marker", f"{c} pen", "marker pen", "marker"),
              "elongated", S.pen(f"{c}_marker_pen", rgba), views=("top",), radius=0.08)
        for c, rgba in cols.items()
    ]


def _cans_bottles() -> list[ObjectSpec]:
    cans = {"red": RED, "blue": BLUE, "green": GREEN, "silver": SILVER}
    out = [
        _item(f"{c} beverage can", c, _ph(f"{c} beverage can", f"{c} can", "beverage can", "can"), "upright",
              S.standing_cylinder(f"{c}_beverage_can", rgba, 0.033, 0.122, 0.2), radius=0.045)
        for c, rgba in cans.items()
    ]
    out.append(_item("coke can", "red", _ph("coke can", "coca-cola can", "red coke can"), "upright",
                     S.standing_cylinder("coke_can", _rgb(0.75, 0.02, 0.05), 0.033, 0.122, 0.2, (
                         Shape("cylinder", (0.0335, 0.025), (0, 0, 0.07), rgba=WHITE, collision=False),)),
                     radius=0.045))
    bottles = [
        ("brown beverage bottle", "brown", _rgb(0.4, 0.2, 0.05),
         ("brown beverage bottle", "brown bottle", "beer bottle"),
         0.032, 0.15, 0.013, 0.07, _rgb(0.8, 0.7, 0.2)),
        ("green beverage bottle", "green", _rgb(0.1, 0.45, 0.15), ("green beverage bottle", "green bottle"),
         0.032, 0.15, 0.013, 0.07, _rgb(0.8, 0.7, 0.2)),
        ("clear water bottle", "clear", CLEAR, ("clear water bottle", "transparent water bottle", "clear bottle"),
         0.034, 0.17, 0.016, 0.04, BLUE),
        ("blue water bottle", "blue", _rgb(0.2, 0.45, 0.9), ("blue water bottle", "blue bottle"),
         0.034, 0.17, 0.016, 0.04, WHITE),
    ]
    for name, colour, rgba, phrases, r, h, nr, nh, cap in bottles:
        out.append(_item(name, colour, _ph(*phrases, "bottle"), "upright",
                         S.bottle(name.replace(" ", "_"), rgba, r, h, nr, nh, cap), radius=0.045))
    out.append(_item("medicine bottle", "orange", _ph("medicine bottle", "pill bottle", "orange medicine bottle"),
                     "upright",
                     S.bottle("medicine_bottle", _rgb(0.9, 0.55, 0.1), 0.024, 0.07, 0.021, 0.005, WHITE, 0.08),
                     radius=0.035))
    for colour, rgba, head in (("white", WHITE, _rgb(0.1, 0.4, 0.9)), ("orange", ORANGE, WHITE)):
        out.append(_item(f"{colour} spray bottle", colour, _ph(f"{colour} spray bottle", "spray bottle"), "upright",
                         S.spray_bottle(f"{colour}_spray_bottle", rgba, head), radius=0.06))
    out.append(_item("pepper bottle", "black", _ph("pepper bottle", "pepper shaker", "pepper grinder"), "upright",
                     S.round_container("pepper_bottle", _rgb(0.15, 0.12, 0.1), 0.026, 0.11, 0.004, 10, 0.15),
                     radius=0.04, particles=16, distractor_ok=False))
    return out


def _cups() -> list[ObjectSpec]:
    return [
        _item("plastic cup", "red", _ph("plastic cup", "red plastic cup", "red cup"), "upright",
              S.round_container("plastic_cup", _rgb(0.9, 0.15, 0.2), 0.031, 0.1, 0.005, 12, 0.05), radius=0.05),
        _item("glass cup", "clear", _ph("glass cup", "glass", "transparent cup"), "upright",
              S.round_container("glass_cup", CLEAR, 0.031, 0.1, 0.005, 12, 0.1), radius=0.05),
    ]


def _tools() -> list[ObjectSpec]:
    def cyl_x(r: float, length: float, x: float, z: float) -> Shape:
        return Shape("cylinder", (r, length), (x, 0, z), (0, HALF_PI, 0))

    specs = [
        ("screwdriver", "handle", "blade",
         ("handle of the screwdriver", "screwdriver handle"), ("blade of the screwdriver", "screwdriver blade",
                                                              "shaft of the screwdriver"),
         _rgb(0.9, 0.7, 0.05), METAL, cyl_x(0.014, 0.1, 0, 0.014), (cyl_x(0.004, 0.1, 0.1, 0.014),)),
        ("claw hammer", "handle", "head",
         ("handle of the claw hammer", "claw hammer handle", "hammer handle"),
         ("head of the claw hammer", "hammer head"),
         _rgb(0.15, 0.15, 0.15), METAL, Shape("box", (0.2, 0.026, 0.02), (0, 0, 0.014)),
         (Shape("box", (0.03, 0.11, 0.028), (0.115, 0, 0.014)),)),
        ("rubber mallet", "handle", "head",
         ("handle of the rubber mallet", "mallet handle"), ("head of the rubber mallet", "mallet head"),
         WOOD, BLACK, cyl_x(0.013, 0.2, 0, 0.03), (Shape("cylinder", (0.03, 0.1), (0.125, 0, 0.03), (HALF_PI, 0, 0)),)),
        ("kitchen knife", "handle", "blade",
         ("handle of the kitchen knife", "kitchen knife handle", "knife handle"),
         ("blade of the kitchen knife", "kitchen knife blade"),
         BLACK, METAL, Shape("box", (0.11, 0.022, 0.02), (0, 0, 0.01)),
         (Shape("box", (0.17, 0.04, 0.003), (0.14, 0.006, 0.004)),)),
        ("butter knife", "handle", "blade",
         ("handle of the butter knife", "butter knife handle"), ("blade of the butter knife", "butter knife blade"),
         SILVER, SILVER, Shape("box", (0.1, 0.018, 0.01), (0, 0, 0.005)),
         (Shape("box", (0.09, 0.022, 0.003), (0.095, 0, 0.003)),)),
    ]
    out = []
    for name, hpart, bpart, hph, bph, hrgba, brgba, handle, head in specs:
        stem = name.replace(" ", "_")
        links = S.tool(f"{stem}_{hpart}", f"{stem}_{bpart}", hrgba, brgba, handle, head)
        parts = (PartSpec(f"{stem}_{hpart}", f"{name} {hpart}", _ph(*hph)),
                 PartSpec(f"{stem}_{bpart}", f"{name} {bpart}", _ph(*bph)))
        out.append(_item(name, "", _ph(name), "elongated", links, views=("top",), parts=parts,
                         grasp_part=f"{name} {hpart}", radius=0.14))
    return out


def _cutlery() -> list[ObjectSpec]:
    fork = [Link("fork", (
        Shape("box", (0.11, 0.014, 0.006), (-0.03, 0, 0.003)),
        Shape("box", (0.05, 0.026, 0.004), (0.05, 0, 0.002)),
    ), SILVER, 0.04)]
    spoon = S.tool("spoon_handle", "spoon_bowl", SILVER, SILVER,
                   Shape("box", (0.12, 0.014, 0.004), (-0.04, 0, 0.002)),
                   (Shape("cylinder", (0.02, 0.006), (0.04, 0, 0.003)),), 0.03, 0.02)
    return [
        _item("fork", "silver", _ph("fork", "silver fork"), "elongated", fork, views=("top",), radius=0.09),
        _item("spoon", "silver", _ph("spoon", "silver spoon"), "elongated", spoon, views=("top",), radius=0.09,
              parts=(PartSpec("spoon_handle", "spoon handle", _ph("handle of the spoon", "spoon handle")),
                     PartSpec("spoon_bowl", "spoon bowl", _ph("bowl of the spoon", "head of the spoon"))),
              grasp_part="spoon handle"),
    ]


def _tea_glasses() -> list[ObjectSpec]:
    tea_bag = [Link("tea_bag", (
        Shape("box", (0.045, 0.055, 0.014), (0, 0, 0.007)),  # a plump (pyramid-style) bag: graspable
        Shape("box", (0.015, 0.02, 0.002), (0.06, 0, 0.001), rgba=_rgb(0.9, 0.2, 0.2)),
        Shape("box", (0.03, 0.002, 0.002), (0.035, 0, 0.002), rgba=WHITE, collision=False),
    ), _rgb(0.85, 0.75, 0.55), 0.01)]
    lens = _rgb(0.1, 0.1, 0.12)
    glasses = [Link("eyeglasses", (
        Shape("cylinder", (0.024, 0.008), (0.032, 0, 0.004)),
        Shape("cylinder", (0.024, 0.008), (-0.032, 0, 0.004)),
        Shape("box", (0.02, 0.006, 0.006), (0, 0, 0.006)),
        Shape("box", (0.11, 0.005, 0.005), (0, 0.028, 0.004)),
    ), lens, 0.03)]
    return [
        _item("tea bag", "beige", _ph("tea bag", "teabag"), "flat", tea_bag, views=("top",), radius=0.05),
        _container("tea cup", "white", _ph("tea cup", "teacup", "cup"),
                   S.round_container("tea_cup", _rgb(0.97, 0.93, 0.85), 0.042, 0.065, 0.005, 12, 0.2,
                                     extra=(Shape("box", (0.02, 0.01, 0.03), (0.052, 0, 0.04)),)), radius=0.055),
        _container("white mug", "white", _ph("white mug", "mug"), S.mug("white_mug", WHITE), radius=0.07),
        _container("blue mug", "blue", _ph("blue mug", "mug"), S.mug("blue_mug", _rgb(0.15, 0.3, 0.8)), radius=0.07),
        _item("eyeglasses", "black", _ph("eyeglasses", "glasses", "pair of glasses", "spectacles"), "flat",
              glasses, views=("top",), radius=0.07),
        _container("eyeglass box", "blue", _ph("eyeglass box", "glasses case", "glasses box"),
                   S.rect_container("eyeglass_box", _rgb(0.1, 0.15, 0.4), (0.18, 0.075, 0.045), 0.005, 0.15),
                   radius=0.1),
    ]


def _containers() -> list[ObjectSpec]:
    return [
        _container("bowl", "white", _ph("bowl", "white bowl"),
                   S.round_container("bowl", _rgb(0.92, 0.92, 0.88), 0.075, 0.055, 0.006, 12, 0.3), radius=0.085),
        _container("plate", "white", _ph("plate", "white plate"), S.plate("plate", _rgb(0.96, 0.96, 0.96)),
                   radius=0.12),
        _container("basket", "brown", _ph("basket", "brown basket", "wicker basket"),
                   S.rect_container("basket", _rgb(0.6, 0.42, 0.2), (0.24, 0.18, 0.1), 0.008, 0.5), radius=0.15),
        _container("bucket", "blue", _ph("bucket", "blue bucket"),
                   S.round_container("bucket", _rgb(0.2, 0.5, 0.75), 0.09, 0.14, 0.006, 14, 0.5), radius=0.1),
        _container("rectangle basket", "grey", _ph("rectangle basket", "rectangular basket", "grey basket"),
                   S.rect_container("rectangle_basket", _rgb(0.55, 0.55, 0.58), (0.25, 0.14, 0.07), 0.006, 0.4),
                   radius=0.15),
    ]


def _umbrella() -> ObjectSpec:
    links = [Link("umbrella", (
        Shape("capsule", (0.028, 0.32), (0.03, 0, 0.028), (0, HALF_PI, 0)),
        Shape("cylinder", (0.006, 0.08), (-0.18, 0, 0.028), (0, HALF_PI, 0), rgba=METAL),
        Shape("cylinder", (0.012, 0.09), (-0.26, 0, 0.028), (0, HALF_PI, 0), rgba=BLACK),
    ), _rgb(0.1, 0.12, 0.35), 0.3)]
    return _item("umbrella", "navy", _ph("umbrella", "folded umbrella", "blue umbrella"), "elongated", links,
                 views=("top",), radius=0.2)


# Closet geometry (m). Front faces -x (towards the robot); left = +y as the robot sees it.
CLOSET_W, CLOSET_D, CLOSET_H = 0.44, 0.24, 0.5
DRAWER_H = 0.14
DOOR_RANGE = (0.0, HALF_PI)
DRAWER_RANGE = (0.0, 0.18)
CLOSET_LEGS = 0.1  # the closet stands on legs so the drawer handle is within easy reach


def _closet() -> ObjectSpec:
    w, d, h, t = CLOSET_W, CLOSET_D, CLOSET_H, 0.012
    leg = CLOSET_LEGS
    wood = _rgb(0.62, 0.45, 0.3)
    door = _rgb(0.78, 0.62, 0.42)
    metal = _rgb(0.2, 0.2, 0.22)
    carcass = (
        Shape("box", (d, w, t), (0, 0, leg + t / 2)),  # bottom
        Shape("box", (d, w, t), (0, 0, leg + h - t / 2)),  # top
        Shape("box", (d, t, h), (0, w / 2 - t / 2, leg + h / 2)),
        Shape("box", (d, t, h), (0, -w / 2 + t / 2, leg + h / 2)),
        Shape("box", (t, w, h), (d / 2 - t / 2, 0, leg + h / 2)),  # back
        Shape("box", (d, w, t), (0, 0, leg + DRAWER_H + t / 2)),  # shelf above the drawer
    ) + tuple(Shape("box", (0.03, 0.03, leg), (sx * (d / 2 - 0.015), sy * (w / 2 - 0.015), leg / 2))
              for sx in (-1, 1) for sy in (-1, 1))
    door_h = h - DRAWER_H - 2 * t
    door_w = w / 2 - 0.004
    zc = leg + DRAWER_H + t + door_h / 2
    front_x = -d / 2 - 0.006
    # Doors: link frame on the hinge (outer vertical edge); the panel extends towards the middle.
    # The left door opens with a negative angle about +z, the right door with a positive one,
    # both swinging towards -x (the robot). The joint range is stored as the opening magnitude.
    left_door = Link("left_door", (Shape("box", (0.012, door_w, door_h), (0, -door_w / 2, 0)),), door, 0.4,
                     parent="closet", joint="revolute", joint_xyz=(front_x, w / 2, zc), joint_axis=(0, 0, -1),
                     limits=DOOR_RANGE, damping=0.2, friction=0.02)
    right_door = Link("right_door", (Shape("box", (0.012, door_w, door_h), (0, door_w / 2, 0)),), door, 0.4,
                      parent="closet", joint="revolute", joint_xyz=(front_x, -w / 2, zc), joint_axis=(0, 0, 1),
                      limits=DOOR_RANGE, damping=0.2, friction=0.02)

    def bar(length: float, vertical: bool) -> tuple[Shape, ...]:
        rpy = (0, 0, 0) if vertical else (HALF_PI, 0, 0)
        return (Shape("cylinder", (0.007, length), (-0.035, 0, 0), rpy),
                Shape("box", (0.035, 0.01, 0.01), (-0.0175, 0, length / 2 - 0.01) if vertical
                      else (-0.0175, length / 2 - 0.01, 0)),
                Shape("box", (0.035, 0.01, 0.01), (-0.0175, 0, -length / 2 + 0.01) if vertical
                      else (-0.0175, -length / 2 + 0.01, 0)))

    left_handle = Link("left_closet_handle", bar(0.11, True), metal, 0.05, parent="left_door",
                       joint_xyz=(-0.006, -door_w + 0.04, 0))
    right_handle = Link("right_closet_handle", bar(0.11, True), metal, 0.05, parent="right_door",
                        joint_xyz=(-0.006, door_w - 0.04, 0))
    dw, dd, dh = w - 2 * t - 0.004, d - 0.03, DRAWER_H - t - 0.02
    drawer = Link("drawer", (
        Shape("box", (0.014, w - 0.006, DRAWER_H - 0.004), (-dd / 2 - 0.007, 0, 0), rgba=door),  # front panel
        Shape("box", (dd, dw, 0.008), (0, 0, -dh / 2 + 0.004)),
        Shape("box", (0.008, dw, dh), (dd / 2 - 0.004, 0, 0)),
        Shape("box", (dd, 0.008, dh), (0, dw / 2 - 0.004, 0)),
        Shape("box", (dd, 0.008, dh), (0, -dw / 2 + 0.004, 0)),
    ), wood, 0.4, parent="closet", joint="prismatic", joint_xyz=(-d / 2 + dd / 2, 0, leg + t + DRAWER_H / 2),
        joint_axis=(-1, 0, 0), limits=DRAWER_RANGE, damping=1.0, friction=0.05)
    drawer_handle = Link("drawer_handle", bar(0.14, False), metal, 0.05, parent="drawer",
                         joint_xyz=(-dd / 2 - 0.014, 0, 0))
    links = (Link("closet", carcass, wood, 0.0), left_door, right_door, left_handle, right_handle, drawer,
             drawer_handle)
    parts = (
        PartSpec("left_door", "left closet door", _ph("left closet door", "left door", "left door of the closet"),
                 DOOR_RANGE),
        PartSpec("right_door", "right closet door",
                 _ph("right closet door", "right door", "right door of the closet"), DOOR_RANGE),
        PartSpec("left_closet_handle", "left closet handle",
                 _ph("left closet handle", "handle of the left closet door", "left door handle")),
        PartSpec("right_closet_handle", "right closet handle",
                 _ph("right closet handle", "handle of the right closet door", "right door handle")),
        PartSpec("drawer", "drawer", _ph("drawer"), DRAWER_RANGE),
        PartSpec("drawer_handle", "drawer handle", _ph("drawer handle", "handle of the drawer"),
                 front_roll=HALF_PI),
    )
    return ObjectSpec("closet", "brown", _ph("closet", "cabinet", "wooden closet"), "articulated", "fixture", links,
                      views=("front",), parts=parts, radius=0.3, fixed_base=True, distractor_ok=False)


@dataclass(frozen=True)
class Catalogue:
    """All objects by name, with phrase look-up."""

    objects: tuple[ObjectSpec, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate catalogue names: {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def get(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"unknown object {name!r}; catalogue has: {', '.join(self.names)}")

    def all_phrases(self) -> set[str]:
        out: set[str] = set()
        for o in self.objects:
            out.update(o.phrases)
            for p in o.parts:
                out.update(p.phrases)
        return out


@cache
def catalogue() -> Catalogue:
    """The built-in catalogue (targets, containers, the closet, the pepper bottle)."""
    objs = _fruits() + _pens() + _cans_bottles() + _cups() + _tools() + _cutlery() + _tea_glasses()
    objs += _containers() + [_umbrella(), _closet()]
    return Catalogue(tuple(objs))
