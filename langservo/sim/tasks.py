"""Task scenes for the 46 suite rows, their primitives and success checks.

`reset_task` places what a row needs (the target, the
carried object and the container, the plate under the fork, the bowl under the spoon, the
closet), optional distractors that share no phrase with the prompts (so prompts stay
unambiguous), and moves the arm to a random start pose that sees the target top-down or
frontally.

Success (checked by `TaskScene.success()`, explained by `TaskScene.reason()`):
- reach-and-grasp: the gripper holds the target (by the named part, for "the handle of ...") and
  its lowest point is >= 5 cm above where it started.
- pick-and-place: the carried object is released, touches the container and not the table, and
  its centre is inside the container's footprint (and above the container's bottom).
- pull-open: the door or drawer joint is opened by >= 60% of its range (doors: 0..90 deg, so
  >= 54 deg; drawer: 0..18 cm, so >= 10.8 cm).
- grasp-and-pour: at least half of the pepper particles lie on the plate (within its radius,
  below 4 cm above it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pybullet as pb

from langservo.outcome import PrimitiveOutcome
from langservo.sim import panda, primitives
from langservo.sim.objects import ObjectSpec, PartSpec, catalogue
from langservo.sim.physics import joint_info
from langservo.sim.views import look_at_object
from langservo.sim.world import Observation, SceneObject, SimWorld
from langservo.tasktable import TaskRow, get_task

LIFT_SUCCESS = 0.05  # m
OPEN_FRACTION = 0.6
# Share of the image the container must cover, past the object in the hand, at the place stage's
# viewing pose (at 336 px: 1129 px; a mug seen from the usual 20-34 cm covers 1500-3800).
PLACE_VIEW_PIXELS = 0.01
# ... and the share of the container that the object in the hand may not hide there, so the place
# stage sees the container's whole outline once (the carried object hides it as they are aligned).
PLACE_VIEW_SHARE = 0.8
POUR_FRACTION = 0.5
# How far past the bottle's top the pour row's (top-down) grasp reaches (m; other rows 3.5 cm): held
# deeper, the palm sat 1 cm over the open mouth and the tilted bottle's pepper jammed against it.
POUR_GRASP_DEPTH = 0.012

# Objects a row needs besides its prompts (the paper's "fork in the plate", "spoon in the bowl").
SUPPORTS = {"rg25": "plate", "rg26": "bowl"}


def candidates(phrase: str) -> list[tuple[ObjectSpec, PartSpec | None]]:
    """Catalogue objects (and parts) a phrase can name."""
    out: list[tuple[ObjectSpec, PartSpec | None]] = []
    for o in catalogue().objects:
        if phrase in o.phrases:
            out.append((o, None))
        out += [(o, p) for p in o.parts if phrase in p.phrases]
    if not out:
        raise KeyError(f"no catalogue object answers to {phrase!r}")
    return out


@dataclass
class TaskScene:
    """One task episode in a `SimWorld`."""

    world: SimWorld
    task: TaskRow
    view: str
    target: SceneObject  # grasp target (object-gripper) or the container/plate (object-object)
    target_part: PartSpec | None = None
    carried: SceneObject | None = None
    support: SceneObject | None = None
    distractors: list[SceneObject] = field(default_factory=list)
    start_view_ok: bool = True
    initial_bottom: float = 0.0  # lowest z of what must be lifted, at the start
    stage: Literal["grasp", "place", "done"] = "grasp"
    log: list[str] = field(default_factory=list)

    # --- prompts and oracle masks -------------------------------------------------------------

    @property
    def grasp_prompt(self) -> str:
        """Phrase of what the gripper must reach first (carried object for object-object rows)."""
        return self.task.prompt_carried or self.task.prompt_target

    @property
    def place_prompt(self) -> str | None:
        return self.task.prompt_target if self.task.prompt_carried else None

    @property
    def grasp_object(self) -> SceneObject:
        return self.carried if self.carried is not None else self.target

    def mask(self, phrase: str, obs: Observation) -> np.ndarray:
        """Ground-truth mask (H,W) bool of one of this scene's phrases (oracle perception)."""
        return self.world.mask_for(phrase, obs)

    # --- primitives ---------------------------------------------------------------------------

    def grasp(self, pixel: tuple[float, float] | None = None) -> PrimitiveOutcome:
        """Descend, close, lift (after the grasp-stage servo). For pull-open rows use `pull`."""
        if self.task.context == "grasp-and-pour":
            r = primitives.grasp(self.world, pixel, depth=POUR_GRASP_DEPTH)
        else:
            r = primitives.grasp(self.world, pixel)
        self.log.append(r.reason)
        if r.ok and self.task.prompt_carried:
            self.stage = "place"
        return r

    def view_place_target(self, rng: np.random.Generator) -> bool:
        """Start of the place stage: teleport (holding the object) to a top-down pose that sees
        the container past the object in the hand, as the paper's robot moves to a viewing pose
        after grasping."""
        if self.carried is None:
            raise RuntimeError(f"{self.task.id} has no place stage")
        w = self.world
        held = w.robot.holding()
        carried: list[int] = []
        if held is not None:
            # The held object (and its contents) moves with the hand at every sampled pose, so the
            # pose is judged by what the camera sees past the object in the hand.
            owner = next((o for o in w.objects if o.body == held[0]), None)
            carried = [held[0]] + (owner.particles if owner else [])
        # A view where the container is well in sight first (PLACE_VIEW_PIXELS of the image, and
        # PLACE_VIEW_SHARE of it, past the object in the hand); failing that, one with PLACE_VIEW_PIXELS
        # only; failing that, any view that sees it at all.
        cam = w.camera
        pixels = int(PLACE_VIEW_PIXELS * cam.width * cam.height)
        ok = (look_at_object(w, self.target, "top", rng, carried=carried, min_pixels=pixels,
                             min_visible_share=PLACE_VIEW_SHARE)
              or look_at_object(w, self.target, "top", rng, carried=carried, min_pixels=pixels)
              or look_at_object(w, self.target, "top", rng, carried=carried))
        if carried:
            w.step_time(0.2)
        return ok

    def place(self, pixel: tuple[float, float] | None = None) -> PrimitiveOutcome:
        r = primitives.place(self.world, pixel)
        self.log.append(r.reason)
        self.stage = "done"
        return r

    def pull(self, pixel: tuple[float, float] | None = None) -> PrimitiveOutcome:
        joint = self._opening_joint()
        r = primitives.pull(self.world, self.target, joint, pixel)
        self.log.append(r.reason)
        self.stage = "done"
        return r

    def pour(self, pixel: tuple[float, float] | None = None) -> PrimitiveOutcome:
        r = primitives.pour(self.world, pixel)
        self.log.append(r.reason)
        self.stage = "done"
        return r

    def finish(self, grasp_pixel: tuple[float, float] | None = None,
               place_pixel: tuple[float, float] | None = None) -> PrimitiveOutcome:
        """The primitive of the current stage for this row's context."""
        ctx = self.task.context
        if ctx == "pull-open":
            return self.pull(grasp_pixel)
        if self.stage == "grasp":
            return self.grasp(grasp_pixel)
        if ctx == "grasp-and-pour":
            return self.pour(place_pixel)
        return self.place(place_pixel)

    # --- success ------------------------------------------------------------------------------

    def _opening_joint(self) -> int:
        """Link index of the door/drawer joint that the target handle opens."""
        if self.target_part is None:
            raise RuntimeError(f"{self.task.id}: no handle part")
        obj = self.target
        link = obj.link_index(self.target_part)
        while link >= 0:
            info = joint_info(self.world.client, obj.body, link)
            if info.type in (pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC):
                return link
            link = info.parent_index
        raise RuntimeError(f"{self.task.id}: the handle is not on a moving joint")

    def check(self) -> tuple[bool, str]:
        """(success, reason) for the row's context, from the current physics state."""
        w = self.world
        ctx = self.task.context
        if ctx == "reach-and-grasp":
            obj = self.grasp_object
            held = w.robot.holding()
            lo = _lowest(w, obj.body)
            lifted = lo - self.initial_bottom
            if held is None or held[0] != obj.body:
                return False, f"target not held (lifted {lifted * 100:.1f} cm)"
            if self.target_part is not None and held[1] != obj.link_index(self.target_part):
                # "the handle of the butter knife" held by its blade is not the task done.
                return False, (f"held by the {_link_label(obj, held[1])}, not the {self.target_part.name} "
                               f"(lifted {lifted * 100:.1f} cm)")
            if lifted < LIFT_SUCCESS:
                return False, f"target held but lifted only {lifted * 100:.1f} cm (< {LIFT_SUCCESS * 100:.0f} cm)"
            return True, f"target held and lifted {lifted * 100:.1f} cm"
        if ctx == "pick-and-place":
            return _resting_in(w, self.carried, self.target)
        if ctx == "pull-open":
            joint = self._opening_joint()
            info = joint_info(w.client, self.target.body, joint)
            q = pb.getJointState(self.target.body, joint, physicsClientId=w.client)[0]
            frac = (q - info.lower_limit) / (info.upper_limit - info.lower_limit)
            unit = "deg" if info.type == pb.JOINT_REVOLUTE else "cm"
            val = math.degrees(q) if unit == "deg" else q * 100
            ok = frac >= OPEN_FRACTION
            return ok, f"opened {frac * 100:.0f}% of the range ({val:.1f} {unit}); need {OPEN_FRACTION * 100:.0f}%"
        if ctx == "grasp-and-pour":
            assert self.carried is not None
            n = len(self.carried.particles)
            on = _particles_on_plate(w, self.carried.particles, self.target)
            ok = n > 0 and on >= POUR_FRACTION * n
            return ok, f"{on}/{n} particles on the plate; need {math.ceil(POUR_FRACTION * n)}"
        raise ValueError(f"unknown context {ctx!r}")

    def success(self) -> bool:
        return self.check()[0]

    def reason(self) -> str:
        return self.check()[1]


def _link_label(obj: SceneObject, link: int) -> str:
    """The part name of `link` of `obj` ("rest of the <object>" for a link that is no named part)."""
    for part in obj.spec.parts:
        if obj.link_index(part) == link:
            return part.name
    return f"rest of the {obj.name}"


def _lowest(world: SimWorld, body: int) -> float:
    lo, _ = primitives._aabb(world, body)
    return float(lo[2])


def _resting_in(world: SimWorld, carried: SceneObject | None, container: SceneObject) -> tuple[bool, str]:
    if carried is None:
        return False, "no carried object"
    held = world.robot.holding()
    if held is not None and held[0] == carried.body:
        return False, "the carried object is still in the gripper"
    c = world.client
    touches = pb.getContactPoints(bodyA=carried.body, bodyB=container.body, physicsClientId=c)
    on_table = pb.getContactPoints(bodyA=carried.body, bodyB=world.table, physicsClientId=c)
    lo, hi = primitives._aabb(world, carried.body)
    centre = (lo + hi) / 2
    k_lo, k_hi = primitives._aabb(world, container.body)
    inside = bool(np.all(centre[:2] >= k_lo[:2]) and np.all(centre[:2] <= k_hi[:2]) and centre[2] >= k_lo[2])
    if on_table:
        return False, "the carried object touches the table"
    if not touches:
        return False, "the carried object does not touch the container"
    if not inside:
        return False, "the carried object is not over the container"
    return True, "the carried object rests in/on the container"


def _particles_on_plate(world: SimWorld, particles: list[int], plate: SceneObject) -> int:
    pos, _ = pb.getBasePositionAndOrientation(plate.body, physicsClientId=world.client)
    lo, hi = primitives._aabb(world, plate.body)
    radius = float(min(hi[0] - lo[0], hi[1] - lo[1]) / 2)
    n = 0
    for p in particles:
        q, _ = pb.getBasePositionAndOrientation(p, physicsClientId=world.client)
        if math.hypot(q[0] - pos[0], q[1] - pos[1]) <= radius and q[2] <= hi[2] + 0.04:
            n += 1
    return n


def _pick(rng: np.random.Generator, phrase: str) -> tuple[ObjectSpec, PartSpec | None]:
    opts = candidates(phrase)
    return opts[int(rng.integers(len(opts)))]


def _views(spec: ObjectSpec, task: TaskRow) -> tuple[str, ...]:
    if task.context == "grasp-and-pour":
        return ("top",)  # the bottle is grasped from above so it stays upright when looking at the plate
    return spec.views


def reset_task(world: SimWorld, task_id: str, rng: np.random.Generator, view: str | None = None,
               distractors: int | tuple[int, int] = (0, 2),
               distractor_names: Sequence[str] | None = None) -> TaskScene:
    """Place the row's objects and move the arm to a random start pose seeing the grasp target.

    distractor_names: catalogue objects the distractors are drawn from (None: every distractor-ok object);
    either way an object that shares a phrase with the prompts or the scene is left out."""
    task = get_task(task_id)
    if view not in (None, "top", "front"):
        raise ValueError(f"view must be 'top', 'front' or None, got {view!r}")
    world.clear_objects()
    world.robot.reset_joints(panda.HOME_Q, fingers=panda.FINGER_OPEN)
    phrases = [p for p in (task.prompt_carried, task.prompt_target) if p]
    grasp_phrase = task.prompt_carried or task.prompt_target
    g_spec, g_part = _pick(rng, grasp_phrase)
    used_names = {g_spec.name}
    target: SceneObject
    carried = support = None
    if task.context == "pull-open":
        y = float(rng.uniform(-0.08, 0.08))
        target = world.add_object(g_spec.name, [0.76, y], float(rng.uniform(-0.12, 0.12)), "target")
        grasp_obj = target
    elif task.prompt_carried:
        t_spec, _ = _pick(rng, task.prompt_target)
        used_names.add(t_spec.name)
        placed = world.place_random(rng, [t_spec.name, g_spec.name], ["container", "carried"])
        if len(placed) != 2:
            raise RuntimeError(f"{task_id}: could not place {t_spec.name} and {g_spec.name}")
        target, carried = placed
        grasp_obj = carried
    elif task_id in SUPPORTS:
        sup = world.place_random(rng, [SUPPORTS[task_id]], ["support"])[0]
        used_names.add(sup.name)
        support = sup
        pos, _ = pb.getBasePositionAndOrientation(sup.body, physicsClientId=world.client)
        yaw = float(rng.uniform(-math.pi, math.pi))
        if g_spec.name == "spoon":
            # The spoon lies in the bowl with its bowl inside and the handle over the rim.
            d = np.array([math.cos(yaw), math.sin(yaw)])
            target = world.add_object("spoon", np.array(pos[:2]) - 0.02 * d, yaw, "target", z=0.03)
            pb.resetBasePositionAndOrientation(
                target.body, [pos[0] - 0.02 * d[0], pos[1] - 0.02 * d[1], 0.04],
                pb.getQuaternionFromEuler([0, -0.35, yaw]), physicsClientId=world.client)
        else:
            target = world.add_object(g_spec.name, pos[:2], yaw, "target", z=0.012)
        grasp_obj = target
    else:
        target = world.place_random(rng, [g_spec.name], ["target"])[0]
        grasp_obj = target
    # Distractors: objects sharing no phrase with the prompts' candidates.
    lo, hi = (distractors, distractors) if isinstance(distractors, int) else distractors
    k = int(rng.integers(lo, hi + 1)) if hi > 0 else 0
    if k:
        banned = set(phrases)
        for o in world.objects:
            banned.update(o.spec.phrases)
            for p in o.spec.parts:
                banned.update(p.phrases)
        allowed = None if distractor_names is None else set(distractor_names)
        pool = [o.name for o in catalogue().objects
                if (o.distractor_ok if allowed is None else o.name in allowed)
                and o.name not in used_names and not (banned & _all_phrases(o))]
        names = [pool[i] for i in rng.choice(len(pool), size=min(k, len(pool)), replace=False)]
        world.place_random(rng, names, keep=list(world.objects))
    world.settle()
    scene_distractors = [o for o in world.objects if o.role == "distractor"]
    views = _views(grasp_obj.spec, task)
    chosen = view or views[int(rng.integers(len(views)))]
    part_name = g_part.name if g_part is not None else (grasp_obj.spec.grasp_part or None)
    roll = (g_part.front_roll if g_part is not None else grasp_obj.spec.front_roll) if chosen == "front" else 0.0
    ok = look_at_object(world, grasp_obj, chosen, rng, part=part_name, roll=roll)
    target_part = g_part if not task.prompt_carried else None
    return TaskScene(world, task, chosen, target, target_part, carried, support, scene_distractors, ok,
                     _lowest(world, grasp_obj.body))


def _all_phrases(o: ObjectSpec) -> set[str]:
    out = set(o.phrases)
    for p in o.parts:
        out.update(p.phrases)
    return out
