"""Object kinds: which constraints an object's shape calls for.

The rule planner names no task; it looks up the object's *kind* from the words of its noun phrase
and takes the constraints from the kind. The defaults follow the labelling of the task table
(`langservo/tasktable/paper_tasks.csv`):

=============  ===============================  ===========  ==============  ===========  ========
kind           examples                         grasp        carry (grasp)   pour (grasp)  oriented
=============  ===============================  ===========  ==============  ===========  ========
round          apple, lemon, ball, strawberry   p2p          p2p             p2p           no
compact        tea bag, sponge, block           p2p          p2p             p2p           no
cylinder       beverage can, jar                p2p          p2p             p2l p2p       no
cup            plastic cup, mug, bowl, plate    p2p          p2p             p2l p2p       no
elongated      pen, banana, fork, eyeglasses    p2p par      p2p par         p2p par       yes
tapered        carrot, parsnip                  p2l par      p2p par         p2p par       yes
long           umbrella, broom                  l2l          l2l p2p         l2l p2p       yes
bottle         water/spray/beverage bottle      p2l          p2l p2p         p2l p2p       yes
small-bottle   medicine bottle, pill bottle     p2p          p2p             p2l p2p       no
tall-glass     glass cup, drinking glass        p2l par      p2l par         p2l p2p       yes
box            box, case, tray                  p2p par      p2p par         p2p par       yes
tool-handle    handle of a tool or cutlery      p2p par      p2p par         p2p par       yes
door-handle    closet / cabinet door handle     l2l p2p      -               -             yes
drawer-handle  drawer handle                    p2l p2p      -               -             yes
=============  ===============================  ===========  ==============  ===========  ========

Why: a round or compact object only needs its centre reached (p2p). Elongated ones also need the
gripper turned to their axis (par); a tapered vegetable may be closed on anywhere along its axis
(p2l) unless it is to be carried, when a fixed grasp point (p2p) keeps it balanced. A long object
is aligned end to end (l2l). A bottle seen from the front is grasped anywhere along its body axis
(p2l); to carry or pour, the grasp point is fixed too (p2p). A vertical door handle is aligned end
to end and centred (l2l p2p); a horizontal drawer handle is met on its line and centred (p2l p2p).

Placing (object-object interaction) always brings the carried object's centre over the target's
(p2p); when both the carried object and the target are *oriented* (have a long axis, e.g. a pen
into a rectangular basket), their axes are also made parallel (par). Pouring goes over the target's
centre (p2p).

Users extend the table with `KindTable.extended(...)` or a JSON file (`KindTable.from_file`):
``{"kinds": {"name": {"grasp": ["p2p"], ...}}, "nouns": {"kettle": "bottle"}, "oriented_modifiers": [...]}``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from langservo.geometry.spec import CONSTRAINT_KINDS


@dataclass(frozen=True)
class ObjectKind:
    """Constraint choice for one shape class.

    grasp: constraints to grasp it where it stands (reach-and-grasp, pull-open).
    carry: to grasp it before placing it elsewhere (pick-and-place); None -> `grasp`.
    pour: to grasp it before pouring from it (grasp-and-pour); None -> `carry`.
    oriented: it has a long axis that matters when placing (adds `par` to the place stage).
    vessel: it holds contents that can be poured out ("pour the X onto ..." carries X itself).
    """

    name: str
    grasp: tuple[str, ...]
    carry: tuple[str, ...] | None = None
    pour: tuple[str, ...] | None = None
    oriented: bool = False
    vessel: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        for role in ("grasp", "carry", "pour"):
            kinds = getattr(self, role)
            if kinds is None:
                continue
            if isinstance(kinds, str):
                kinds = tuple(kinds.split())
            kinds = tuple(kinds)
            object.__setattr__(self, role, kinds)
            if role == "grasp" and not kinds:
                raise ValueError(f"object kind {self.name!r}: 'grasp' needs at least one constraint")
            for k in kinds:
                if k not in CONSTRAINT_KINDS:
                    raise ValueError(
                        f"object kind {self.name!r}: unknown constraint {k!r} in {role!r}; "
                        f"expected one of {', '.join(CONSTRAINT_KINDS)}"
                    )

    def constraints_for(self, role: str) -> tuple[str, ...]:
        """Constraint names for role "grasp", "carry" or "pour"."""
        if role == "grasp":
            return self.grasp
        if role == "carry":
            return self.carry if self.carry is not None else self.grasp
        if role == "pour":
            return self.pour if self.pour is not None else self.constraints_for("carry")
        raise ValueError(f"unknown role {role!r}; expected grasp, carry or pour")


DEFAULT_KINDS: tuple[ObjectKind, ...] = (
    ObjectKind("round", ("p2p",), description="round produce and balls: reach the centre"),
    ObjectKind("compact", ("p2p",), description="small, soft or boxy items without a long axis"),
    ObjectKind("cylinder", ("p2p",), pour=("p2l", "p2p"), vessel=True, description="cans and jars: round from above"),
    ObjectKind("cup", ("p2p",), pour=("p2l", "p2p"), vessel=True, description="cups, mugs and open containers"),
    ObjectKind("elongated", ("p2p", "par"), oriented=True,
               description="pens, cutlery, bananas, eyeglasses: centre + axis"),
    ObjectKind(
        "tapered", ("p2l", "par"), carry=("p2p", "par"), oriented=True,
        description="tapered vegetables: anywhere along the axis; centred when carried",
    ),
    ObjectKind("long", ("l2l",), carry=("l2l", "p2p"), oriented=True, description="long objects: align end to end"),
    ObjectKind(
        "bottle", ("p2l",), carry=("p2l", "p2p"), oriented=True, vessel=True,
        description="bottles: anywhere along the body axis; fixed point to carry or pour",
    ),
    ObjectKind("small-bottle", ("p2p",), pour=("p2l", "p2p"), vessel=True,
               description="small bottles: reach the centre"),
    ObjectKind(
        "tall-glass", ("p2l", "par"), pour=("p2l", "p2p"), oriented=True, vessel=True,
        description="tall drinking glasses: along and parallel to the axis",
    ),
    ObjectKind("box", ("p2p", "par"), oriented=True, description="boxes, cases, trays: rectangular footprint"),
    ObjectKind("tool-handle", ("p2p", "par"), oriented=True, description="handles of tools and cutlery"),
    ObjectKind("door-handle", ("l2l", "p2p"), oriented=True, description="vertical door handles: end to end + centre"),
    ObjectKind("drawer-handle", ("p2l", "p2p"), oriented=True,
               description="horizontal drawer handles: on the line + centre"),
)

# Noun (one or more words, the last being the head) -> kind. Longest match of the phrase's ending wins,
# so "medicine bottle" beats "bottle" and "red pepper" falls to "pepper".
DEFAULT_NOUNS: dict[str, str] = {
    **dict.fromkeys(
        "apple lemon lime orange pepper tomato peach plum pear strawberry onion potato egg kiwi grape "
        "mango avocado cherry ball baseball orb".split(), "round"),
    **{"tennis ball": "round", "bell pepper": "round"},
    **dict.fromkeys("bag teabag sponge block cube eraser toy duck".split(), "compact"),
    **{"tea bag": "compact"},
    **dict.fromkeys("can tin jar".split(), "cylinder"),
    **dict.fromkeys("cup teacup mug bowl plate dish basket bucket bin pot pan container saucer".split(), "cup"),
    **dict.fromkeys(
        "pen marker pencil banana fork spoon knife screwdriver hammer mallet wrench spatula toothbrush "
        "chopstick chopsticks eyeglasses glasses sunglasses spectacles ruler brush scissors ladle whisk "
        "cucumber".split(), "elongated"),
    **{"marker pen": "elongated"},
    **dict.fromkeys("carrot parsnip radish daikon".split(), "tapered"),
    **dict.fromkeys("umbrella broom mop stick cane rod bat pole".split(), "long"),
    **dict.fromkeys("bottle sprayer shaker flask".split(), "bottle"),
    **{"medicine bottle": "small-bottle", "pill bottle": "small-bottle", "vial": "small-bottle"},
    **dict.fromkeys("glass tumbler".split(), "tall-glass"),
    **{"glass cup": "tall-glass", "drinking glass": "tall-glass", "wine glass": "tall-glass"},
    **dict.fromkeys("box case tray crate".split(), "box"),
    "handle": "tool-handle",
    **{f"{fixture} handle": "door-handle"
       for fixture in "door closet wardrobe cabinet cupboard fridge refrigerator locker".split()},
    **{"drawer handle": "drawer-handle", "drawer pull": "drawer-handle"},
}

# Modifiers that make a target oriented whatever its kind ("the rectangle basket").
DEFAULT_ORIENTED_MODIFIERS: frozenset[str] = frozenset({"rectangle", "rectangular", "oblong", "long", "narrow",
                                                        "elongated"})

DEFAULT_KIND_NAME = "compact"  # unknown nouns: reach the centre (p2p), the commonest choice


class UnknownObjectError(KeyError):
    """A noun phrase whose words match no entry of the kind table (only with strict lookup)."""

    def __str__(self) -> str:  # KeyError would print the repr of its argument
        return str(self.args[0])


@dataclass(frozen=True)
class KindTable:
    """Object kinds plus the nouns that name them. Immutable; `extended` returns a new table."""

    kinds: Mapping[str, ObjectKind]
    nouns: Mapping[str, str]
    oriented_modifiers: frozenset[str] = DEFAULT_ORIENTED_MODIFIERS
    default_kind: str | None = DEFAULT_KIND_NAME  # None: unknown nouns raise UnknownObjectError
    _max_words: int = field(init=False, repr=False, default=1)

    def __post_init__(self) -> None:
        kinds = MappingProxyType(dict(self.kinds))
        nouns = MappingProxyType({_norm(k): v for k, v in self.nouns.items()})
        for noun, kind in nouns.items():
            if kind not in kinds:
                raise ValueError(f"noun {noun!r} names unknown kind {kind!r}; known kinds: {', '.join(kinds)}")
        if self.default_kind is not None and self.default_kind not in kinds:
            raise ValueError(f"default kind {self.default_kind!r} is not in the table ({', '.join(kinds)})")
        object.__setattr__(self, "kinds", kinds)
        object.__setattr__(self, "nouns", nouns)
        object.__setattr__(self, "oriented_modifiers", frozenset(self.oriented_modifiers))
        object.__setattr__(self, "_max_words", max((len(n.split()) for n in nouns), default=1))

    @classmethod
    def default(cls) -> "KindTable":
        return cls(kinds={k.name: k for k in DEFAULT_KINDS}, nouns=DEFAULT_NOUNS)

    def extended(
        self,
        kinds: Iterable[ObjectKind] = (),
        nouns: Mapping[str, str] | None = None,
        oriented_modifiers: Iterable[str] = (),
    ) -> "KindTable":
        """A copy with more (or replaced) kinds, nouns and oriented modifiers."""
        return replace(
            self,
            kinds={**self.kinds, **{k.name: k for k in kinds}},
            nouns={**self.nouns, **(nouns or {})},
            oriented_modifiers=self.oriented_modifiers | {m.lower() for m in oriented_modifiers},
        )

    @classmethod
    def from_file(cls, path: str | Path, base: "KindTable | None" = None) -> "KindTable":
        """Extend `base` (default table) with a JSON file of kinds/nouns/oriented_modifiers."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise FileNotFoundError(f"kind table file {path} does not exist") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"kind table file {path} is not valid JSON: {exc}") from None
        return (base or cls.default()).extended_from_dict(data, where=str(path))

    def extended_from_dict(self, data: Mapping[str, Any], where: str = "kind table") -> "KindTable":
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected an object with 'kinds', 'nouns', 'oriented_modifiers'")
        unknown = set(data) - {"kinds", "nouns", "oriented_modifiers"}
        if unknown:
            raise ValueError(f"{where}: unknown keys {sorted(unknown)}; expected kinds, nouns, oriented_modifiers")
        kinds = []
        for name, spec in (data.get("kinds") or {}).items():
            if not isinstance(spec, Mapping) or "grasp" not in spec:
                raise ValueError(f"{where}: kind {name!r} needs at least a 'grasp' list of constraints")
            extra = set(spec) - {"grasp", "carry", "pour", "oriented", "vessel", "description"}
            if extra:
                raise ValueError(f"{where}: kind {name!r} has unknown fields {sorted(extra)}")
            fields = {k: (tuple(v) if isinstance(v, list) else v) for k, v in spec.items()}
            kinds.append(ObjectKind(name=name, **fields))
        return self.extended(kinds, data.get("nouns") or {}, data.get("oriented_modifiers") or ())

    # ------------------------------------------------------------------ lookup
    def match(self, noun_phrase: str) -> tuple[str | None, ObjectKind | None]:
        """(matched noun, kind) for the longest table noun that ends the phrase, or (None, None)."""
        words = _norm(noun_phrase).split()
        # The head noun ends an English noun phrase; when the last words are unknown ("can of red
        # soda"), fall back to the rightmost known noun before them.
        for end in range(len(words), 0, -1):
            for n in range(min(self._max_words, end), 0, -1):
                tail = words[end - n : end]
                for candidate in (" ".join(tail), " ".join(tail[:-1] + [_singular(tail[-1])])):
                    if candidate in self.nouns:
                        return candidate, self.kinds[self.nouns[candidate]]
        return None, None

    def kind_of(self, noun_phrase: str) -> ObjectKind:
        """The kind of the object a noun phrase names ("the red marker pen" -> elongated)."""
        _, kind = self.match(noun_phrase)
        if kind is not None:
            return kind
        if self.default_kind is None:
            raise UnknownObjectError(
                f"no object kind for {noun_phrase!r}: none of its words is in the kind table; add the noun "
                f"with KindTable.extended(nouns={{...}}) or a --kinds JSON file"
            )
        return self.kinds[self.default_kind]

    def is_oriented(self, noun_phrase: str) -> bool:
        """Whether the phrase names something with a long axis (kind or a modifier like 'rectangular')."""
        if set(_norm(noun_phrase).split()) & self.oriented_modifiers:
            return True
        _, kind = self.match(noun_phrase)
        return bool(kind and kind.oriented)

    def is_vessel(self, noun_phrase: str) -> bool:
        _, kind = self.match(noun_phrase)
        return bool(kind and kind.vessel)

    def knows(self, noun_phrase: str) -> bool:
        return self.match(noun_phrase)[0] is not None


def _norm(text: str) -> str:
    return " ".join(re.sub(r"[^a-z0-9' -]+", " ", text.lower()).replace("-", " ").split())


def _singular(word: str) -> str:
    """Crude singular for lookup ("forks" -> "fork", "boxes" -> "box"); "glasses" is in the table itself."""
    if word.endswith(("ches", "shes", "xes", "sses")):
        return word[:-2]
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith("s") and not word.endswith("ss") and len(word) > 3:
        return word[:-1]
    return word
