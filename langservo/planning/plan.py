"""The plan: what a planner decides before control starts.

A plan answers the paper's two questions for one task: which geometric constraints the task needs
(per stage), and which prompts give their points and lines (l1 = the carried object, l2 = the target).
It is plain data, checked on construction, and round-trips through JSON::

    {
      "context": "pick-and-place",
      "interaction": "object-object",
      "prompts": {"carried": "the lemon", "target": "the bowl"},
      "grasp_constraints": [{"kind": "p2p", "source": "gripper", "target": "target"}],
      "place_constraints": [{"kind": "p2p", "source": "carried", "target": "target"}],
      "primitive": "place",
      "origin": "rules"
    }

Stages: the grasp stage servos the gripper (heuristic features) onto the object named by the first
prompt that is picked up (l1 in object-object interaction, else l2); the place stage, used in
object-object interaction only, servos the carried object's features onto the target (l2).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from langservo.geometry.spec import CONSTRAINT_KINDS, ConstraintSpec
from langservo.tasktable import CONTEXTS, TaskRow

INTERACTIONS: tuple[str, ...] = ("object-gripper", "object-object")

# The motion that finishes each context once the servo loop has converged.
CONTEXT_PRIMITIVES: dict[str, str] = {
    "reach-and-grasp": "grasp_lift",  # close the gripper, lift
    "pick-and-place": "place",  # (after grasp + carry) open the gripper over the target
    "pull-open": "pull",  # close on the handle, pull back along the approach axis
    "grasp-and-pour": "pour",  # (after grasp + carry) tilt the carried vessel over the target
}
PRIMITIVES: tuple[str, ...] = tuple(CONTEXT_PRIMITIVES.values())

# Contexts where an object is carried to a target (object-object interaction).
CARRY_CONTEXTS: frozenset[str] = frozenset({"pick-and-place", "grasp-and-pour"})

# An instruction names one task in a sentence (the suite's longest is 51 characters); a longer text is
# not one, and the rule planner would make it a prompt. Prompts are short referring expressions.
MAX_INSTRUCTION_CHARS = 300
MAX_PROMPT_CHARS = 120

# Which feature source each stage's constraints bind (see langservo.geometry.spec).
STAGE_SOURCE: dict[str, str] = {"grasp_constraints": "gripper", "place_constraints": "carried"}


def check_instruction(text: Any) -> str:
    """`text` stripped, or ValueError when it is not a string, empty, or over MAX_INSTRUCTION_CHARS."""
    if not isinstance(text, str):
        raise TypeError(f"the instruction must be a string, got {type(text).__name__}")
    if not text.strip():
        raise ValueError("the instruction is empty")
    if len(text.strip()) > MAX_INSTRUCTION_CHARS:
        raise ValueError(f"the instruction is {len(text.strip())} characters long, over the limit of "
                         f"{MAX_INSTRUCTION_CHARS}: give one task in one sentence, e.g. 'put the lemon in the bowl'")
    return text.strip()


class PlanValidationError(ValueError):
    """A plan that breaks the schema; `field` names the offending field (e.g. "prompts.carried")."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


@dataclass(frozen=True)
class Prompts:
    """Referring expressions for the segmentation model.

    target: l2, what the gripper (object-gripper) or the carried object (object-object) goes to.
    carried: l1, the object picked up and carried (object-object interaction only), else None.
    """

    target: str
    carried: str | None = None

    def to_dict(self) -> dict[str, str | None]:
        return {"carried": self.carried, "target": self.target}


@dataclass
class Plan:
    """A task plan; validated on construction (`PlanValidationError` names the bad field)."""

    context: str
    prompts: Prompts
    grasp_constraints: list[ConstraintSpec]
    place_constraints: list[ConstraintSpec] = field(default_factory=list)
    primitive: str = ""  # "" -> the context's primitive (CONTEXT_PRIMITIVES)
    interaction: str = ""  # "" -> derived from the prompts
    origin: str = ""  # who made it: "rules", "llm", "llm (fell back to rules: ...)", "table"

    def __post_init__(self) -> None:
        self.grasp_constraints = list(self.grasp_constraints)
        self.place_constraints = list(self.place_constraints)
        if not self.primitive and self.context in CONTEXT_PRIMITIVES:
            self.primitive = CONTEXT_PRIMITIVES[self.context]
        if not self.interaction:
            self.interaction = "object-object" if self.prompts.carried else "object-gripper"
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise `PlanValidationError` on the first broken rule."""
        if self.context not in CONTEXTS:
            raise PlanValidationError("context", f"unknown context {self.context!r}; "
                                                 f"expected one of {', '.join(CONTEXTS)}")
        if not isinstance(self.prompts, Prompts):
            raise PlanValidationError("prompts", f"expected Prompts, got {type(self.prompts).__name__}")
        if not isinstance(self.prompts.target, str) or not self.prompts.target.strip():
            raise PlanValidationError("prompts.target",
                                      "empty target prompt (l2); name what the task acts on, e.g. 'the bowl'")
        carried = self.prompts.carried
        if carried is not None and (not isinstance(carried, str) or not carried.strip()):
            raise PlanValidationError("prompts.carried", "empty carried-object prompt (l1); give a phrase or null")
        for name, phrase in (("target", self.prompts.target), ("carried", carried)):
            if phrase is not None and len(phrase) > MAX_PROMPT_CHARS:
                raise PlanValidationError(f"prompts.{name}", f"{len(phrase)} characters, over the limit of "
                                          f"{MAX_PROMPT_CHARS}; a prompt is a short phrase such as 'the red mug'")
        if carried is not None and " ".join(carried.lower().split()) == " ".join(self.prompts.target.lower().split()):
            raise PlanValidationError("prompts.carried", f"the carried object {carried!r} is also the target; "
                                      "an object cannot be put in or poured onto itself: name another target")
        if self.interaction not in INTERACTIONS:
            raise PlanValidationError(
                "interaction", f"unknown interaction {self.interaction!r}; expected one of {', '.join(INTERACTIONS)}"
            )
        carries = self.context in CARRY_CONTEXTS
        if carries and carried is None:
            raise PlanValidationError("prompts.carried",
                                      f"a {self.context} plan needs a carried object (prompt l1); got none")
        if not carries and carried is not None:
            raise PlanValidationError(
                "prompts.carried",
                f"a {self.context} plan carries nothing; drop the carried prompt {carried!r} (or use pick-and-place)"
            )
        expected_interaction = "object-object" if carries else "object-gripper"
        if self.interaction != expected_interaction:
            raise PlanValidationError(
                "interaction", f"a {self.context} plan is {expected_interaction} interaction, not {self.interaction}"
            )
        self._check_stage("grasp_constraints", self.grasp_constraints, required=True)
        self._check_stage("place_constraints", self.place_constraints, required=carries)
        if not carries and self.place_constraints:
            raise PlanValidationError("place_constraints", f"a {self.context} plan has no place stage; leave it empty")
        expected_primitive = CONTEXT_PRIMITIVES[self.context]
        if self.primitive != expected_primitive:
            raise PlanValidationError(
                "primitive",
                f"a {self.context} plan finishes with {expected_primitive!r}, got {self.primitive!r} "
                f"(primitives: {', '.join(PRIMITIVES)})",
            )

    @staticmethod
    def _check_stage(name: str, specs: Sequence[ConstraintSpec], required: bool) -> None:
        if required and not specs:
            raise PlanValidationError(name, f"no constraints; choose at least one of {', '.join(CONSTRAINT_KINDS)}")
        seen: set[str] = set()
        for i, spec in enumerate(specs):
            where = f"{name}[{i}]"
            if not isinstance(spec, ConstraintSpec):
                raise PlanValidationError(where, f"expected a ConstraintSpec, got {type(spec).__name__}")
            if spec.source != STAGE_SOURCE[name]:
                raise PlanValidationError(
                    f"{where}.source", f"{name} bind the {STAGE_SOURCE[name]!r} features, got {spec.source!r}"
                )
            if spec.target != "target":
                raise PlanValidationError(f"{where}.target",
                                          f"constraints bind to the 'target' features, got {spec.target!r}")
            if spec.kind in seen:
                raise PlanValidationError(where, f"constraint {spec.kind!r} is listed twice")
            seen.add(spec.kind)

    # ------------------------------------------------------------------ views
    @property
    def grasp_kinds(self) -> frozenset[str]:
        return frozenset(s.kind for s in self.grasp_constraints)

    @property
    def place_kinds(self) -> frozenset[str]:
        return frozenset(s.kind for s in self.place_constraints)

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        return {
            "context": self.context,
            "interaction": self.interaction,
            "prompts": self.prompts.to_dict(),
            "grasp_constraints": [s.to_dict() for s in self.grasp_constraints],
            "place_constraints": [s.to_dict() for s in self.place_constraints],
            "primitive": self.primitive,
            "origin": self.origin,
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, data: Any, origin: str | None = None) -> "Plan":
        """From a JSON-like mapping. Constraints may be dicts {kind, source, target} or bare kind names;
        a missing source defaults to the stage's ("gripper" / "carried"). Unknown keys are ignored,
        so that model answers with extra commentary fields still load."""
        if not isinstance(data, Mapping):
            raise PlanValidationError("plan", f"expected a JSON object, got {type(data).__name__}")
        if "context" not in data:
            raise PlanValidationError("context", f"missing; expected one of {', '.join(CONTEXTS)}")
        if not isinstance(data["context"], str):
            raise PlanValidationError("context", f"expected a string, got {type(data['context']).__name__}")
        prompts = _prompts_from(data.get("prompts"))
        stages = {name: _specs_from(name, data.get(name, [])) for name in STAGE_SOURCE}
        for key in ("primitive", "interaction", "origin"):
            if data.get(key) is not None and not isinstance(data[key], str):
                raise PlanValidationError(key, f"expected a string, got {type(data[key]).__name__}")
        return cls(
            context=data["context"].strip(),
            prompts=prompts,
            grasp_constraints=stages["grasp_constraints"],
            place_constraints=stages["place_constraints"],
            primitive=(data.get("primitive") or "").strip(),
            interaction=(data.get("interaction") or "").strip(),
            origin=origin if origin is not None else (data.get("origin") or ""),
        )

    @classmethod
    def from_json(cls, text: str, origin: str | None = None) -> "Plan":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise PlanValidationError(
                "plan", f"not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
        return cls.from_dict(data, origin=origin)

    @classmethod
    def from_task_row(cls, row: TaskRow) -> "Plan":
        """The ground-truth plan of one row of the task table."""
        return cls(
            context=row.context,
            prompts=Prompts(target=row.prompt_target, carried=row.prompt_carried or None),
            grasp_constraints=row.grasp_specs(),
            place_constraints=row.place_specs(),
            origin="table",
        )


def _prompts_from(raw: Any) -> Prompts:
    if raw is None:
        raise PlanValidationError("prompts", 'missing; expected {"carried": str or null, "target": str}')
    if isinstance(raw, str):  # a bare target phrase
        return Prompts(target=raw)
    if not isinstance(raw, Mapping):
        raise PlanValidationError("prompts",
                                  f"expected an object with 'target' (and 'carried'), got {type(raw).__name__}")
    target = raw.get("target")
    if not isinstance(target, str):
        raise PlanValidationError("prompts.target", f"expected a string, got {type(target).__name__}")
    carried = raw.get("carried")
    if carried is not None and not isinstance(carried, str):
        raise PlanValidationError("prompts.carried", f"expected a string or null, got {type(carried).__name__}")
    if isinstance(carried, str) and not carried.strip():
        carried = None  # "" means "nothing carried", as in the task table
    return Prompts(target=target.strip(), carried=carried.strip() if carried else None)


def _specs_from(name: str, raw: Any) -> list[ConstraintSpec]:
    if raw is None:
        return []
    if isinstance(raw, str):  # "p2p par", as written in the task table
        raw = raw.split()
    if not isinstance(raw, Sequence):
        raise PlanValidationError(name, f"expected a list of constraints, got {type(raw).__name__}")
    specs: list[ConstraintSpec] = []
    for i, item in enumerate(raw):
        where = f"{name}[{i}]"
        if isinstance(item, str):
            item = {"kind": item}
        if not isinstance(item, Mapping):
            raise PlanValidationError(
                where, f'expected {{"kind", "source", "target"}} or a kind name, got {type(item).__name__}')
        entry = {"source": STAGE_SOURCE[name], "target": "target", **item}
        try:
            specs.append(ConstraintSpec.from_dict(entry))
        except (ValueError, TypeError) as exc:
            raise PlanValidationError(where, str(exc)) from None
    return specs
