"""Random scenes for data generation: catalogue objects and distractors on the table, and an
eye-in-hand pose that looks at one of them (top-down, frontal or random oblique)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet as pb

from langservo.sim import panda
from langservo.sim.objects import catalogue
from langservo.sim.views import ViewKind, look_at_object
from langservo.sim.world import SceneObject, SimWorld


def reset_random_scene(world: SimWorld, rng: np.random.Generator, n_objects: tuple[int, int] = (2, 5),
                       view: ViewKind | None = None, names: Sequence[str] | None = None,
                       closet_prob: float = 0.15) -> list[SceneObject]:
    """Random catalogue objects + distractors on the table and a random eye-in-hand pose that
    looks at one of them (top-down, frontal or random oblique). For data generation.

    `names` restricts the pool (default: every object usable as a distractor); with
    probability `closet_prob` the closet also stands behind them (then the camera may look at
    one of its doors, handles or the drawer, frontally)."""
    lo, hi = n_objects
    if not 1 <= lo <= hi:
        raise ValueError(f"n_objects must be (min, max) with 1 <= min <= max, got {n_objects}")
    world.clear_objects()
    world.robot.reset_joints(panda.HOME_Q, fingers=panda.FINGER_OPEN)
    pool = [o.name for o in catalogue().objects if o.distractor_ok] if names is None else list(names)
    closet = None
    if "closet" in pool or (names is None and rng.random() < closet_prob):
        pool = [n for n in pool if n != "closet"]
        closet = world.add_object("closet", [0.8, float(rng.uniform(-0.1, 0.1))], float(rng.uniform(-0.15, 0.15)))
        for part in closet.spec.parts:  # doors/drawer a little open at random
            if part.joint_range is not None:
                q = float(rng.uniform(0, 0.5)) * (part.joint_range[1] - part.joint_range[0])
                pb.resetJointState(closet.body, closet.links[part.link], q, physicsClientId=world.client)
    k = int(rng.integers(lo, hi + 1))
    chosen = [pool[i] for i in rng.choice(len(pool), size=min(k, len(pool)), replace=False)] if pool else []
    objs = world.place_random(rng, chosen)
    world.settle()
    if closet is not None:
        objs = [closet] + objs
    if objs:
        focus = objs[int(rng.integers(len(objs)))]
        if focus is closet:
            part = closet.spec.parts[int(rng.integers(len(closet.spec.parts)))]
            look_at_object(world, focus, "front", rng, part=part.name, roll=part.front_roll)
        else:
            kind = view or ("top", "front", "random")[int(rng.integers(3))]
            look_at_object(world, focus, kind, rng)
    return objs
