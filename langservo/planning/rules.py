"""The offline rule planner (the default): plain instructions -> Plan, no network.

Two steps, each a small function:
1. `parse_instruction` turns the text into a `ParsedInstruction` (context + noun phrases) with a
   handful of patterns over normalised text (lower case, no punctuation, politeness stripped).
2. `RulePlanner.plan` looks up each noun phrase's kind in a `KindTable` and takes its constraints.

Understood forms (articles, colours and other modifiers are free; "the X's handle" and
"the X by its handle" mean "the handle of the X"):
- grasp:  grasp | grab | pick up | take | get | hold | lift | reach for ...  the OBJECT [in/on/from the PLACE]
- place:  put | place | drop | move | set | insert ...  the OBJECT in/into/on/onto/inside/to the TARGET
          pick up | take | grab ...  the OBJECT and put | place | drop ... it in/on ... the TARGET
- open:   open | pull open | pull ... [open]  the [left | right | top ...] closet door / door / drawer
- pour:   pour the CONTENT [from | out of the VESSEL] onto | into | on | over the TARGET
          pour the VESSEL onto ... the TARGET; pick up the VESSEL and pour it onto ... the TARGET
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from langservo.geometry.spec import ConstraintSpec
from langservo.planning.kinds import KindTable
from langservo.planning.plan import Plan, Prompts, check_instruction

UNDERSTOOD_FORMS: tuple[str, ...] = (
    "grasp | pick up | take | grab | get | hold the OBJECT [in the PLACE]   e.g. 'grasp the apple'",
    "grasp the handle of the OBJECT   e.g. 'grasp the handle of the screwdriver'",
    "put | place | drop | move the OBJECT in | into | on | onto the TARGET   e.g. 'put the lemon in the bowl'",
    "pick up the OBJECT and put | place it in | on the TARGET",
    "open the [left | right] closet door | door | drawer   e.g. 'open the drawer'",
    "pour the CONTENT [from the VESSEL] onto | into the TARGET   e.g. 'pour the pepper onto the plate'",
)


class InstructionError(ValueError):
    """An instruction the rule planner does not understand; the message lists the forms it does."""

    def __init__(self, text: str, reason: str) -> None:
        forms = "\n  ".join(UNDERSTOOD_FORMS)
        super().__init__(
            f"cannot plan {text!r}: {reason}.\nThe rule planner understands:\n  {forms}\n"
            f"(or use --planner llm for free-form instructions)"
        )
        self.text = text
        self.reason = reason


@dataclass(frozen=True)
class ParsedInstruction:
    """What an instruction asks for, as bare noun phrases (no article).

    obj: the object grasped (reach-and-grasp, pull-open: the handle) or carried (pick-and-place,
    grasp-and-pour). target: where the carried object goes (object-object) else None.
    """

    context: str
    obj: str
    target: str | None = None


# ---------------------------------------------------------------------------- vocabulary
_POLITE_PREFIXES = (
    "please", "kindly", "hey robot", "ok robot", "robot", "now", "then", "next", "first",
    "can you", "could you", "would you", "will you", "can u", "i want you to", "i'd like you to",
    "i would like you to", "you should", "go ahead and", "go and", "try to", "carefully", "gently",
    "quickly", "slowly", "just", "let's", "lets",
)
_POLITE_SUFFIXES = ("please", "for me", "now", "thanks", "thank you", "carefully", "gently", "quickly", "slowly", "ok")
_DETERMINERS = frozenset("the a an this that these those my your its his her their our some one".split())

_GRASP_VERBS = (
    "pick up", "pick", "grasp", "grab hold of", "grab", "take hold of", "take", "get hold of", "get", "grip", "seize",
    "hold", "lift up", "lift", "fetch", "reach for", "reach", "collect", "retrieve", "catch", "snatch",
)
_PLACE_VERBS = (
    "put", "place", "drop", "set", "move", "transfer", "lay", "throw", "toss", "insert", "bring",
    "carry", "deposit", "pop", "load", "stick", "store", "stow", "return", "slide", "dunk", "dip", "hang",
)
_POUR_VERBS = ("pour out", "pour", "sprinkle", "shake out", "shake", "dispense", "empty", "tip")
_OPEN_VERBS = ("pull open", "slide open", "swing open", "open up", "open", "pull out", "pull", "slide")

_PLACE_PREPS = (
    "in to", "into", "inside of", "inside", "in", "on to", "onto", "on top of", "on", "to", "over to", "over into",
    "over onto", "over", "at",
)
_POUR_PREPS = ("on to", "onto", "in to", "into", "on top of", "on", "over", "in", "to", "across")
_LOCATIVE_PREPS = (
    "in", "on", "from", "inside", "at", "near", "next to", "beside", "by", "out of", "off", "lying on",
    "lying in", "sitting on", "sitting in", "that is on", "that is in", "which is on", "which is in",
    "that's in", "that's on", "placed on", "placed in", "resting on", "resting in", "under", "behind", "there",
)
_SIDES = frozenset("left right top bottom upper lower middle front back first second third".split())
_FIXTURES = ("drawer", "closet", "wardrobe", "cabinet", "cupboard", "fridge", "refrigerator", "locker", "door")
_PRONOUNS = r"(?:it|them|that|this|those)"


def _alt(words: tuple[str, ...]) -> str:
    # Longest first so that "pick up" wins over "pick" and "into" over "in".
    return "|".join(re.escape(w) for w in sorted(set(words), key=len, reverse=True))


_GRASP_RE = re.compile(rf"^(?:{_alt(_GRASP_VERBS)}) (?P<obj>.+?)(?: up)?$")
_PLACE_RE = re.compile(
    rf"^(?:{_alt(_PLACE_VERBS)}) (?P<obj>.+?) (?:(?:down|back) )?(?:{_alt(_PLACE_PREPS)}) (?P<target>.+)$"
)
_GRASP_THEN_PLACE_RE = re.compile(
    rf"^(?:{_alt(_GRASP_VERBS)}) (?P<obj>.+?)(?: up)? (?:and )?(?:then )?(?:{_alt(_PLACE_VERBS)}) {_PRONOUNS}"
    rf"(?: down| back)? (?:{_alt(_PLACE_PREPS)}) (?P<target>.+)$"
)
_POUR_RE = re.compile(
    rf"^(?:{_alt(_POUR_VERBS)}) (?P<content>.+?)(?: (?:from|out of) (?P<vessel>.+?))?"
    rf" (?:{_alt(_POUR_PREPS)}) (?P<target>.+)$"
)
_GRASP_THEN_POUR_RE = re.compile(
    rf"^(?:{_alt(_GRASP_VERBS)}) (?P<vessel>.+?)(?: up)? (?:and )?(?:then )?(?:{_alt(_POUR_VERBS)})(?: {_PRONOUNS})?"
    rf"(?: (?:its )?(?:content|contents))?(?: out)? (?:{_alt(_POUR_PREPS)}) (?P<target>.+)$"
)
# Verbless "the lemon into the bowl": only with prepositions that cannot end a noun phrase.
_VERBLESS_PLACE_RE = re.compile(r"^(?P<obj>.+?) (?:into|onto|in to|on to|inside) (?P<target>.+)$")
_RELATIVE_RE = re.compile(r" (?:that|which|who) (?:is|are|has|have|looks|'s)\b.*$")
_OPEN_RE = re.compile(rf"^(?:{_alt(_OPEN_VERBS)}) (?P<what>.+?)(?: open| out)?$")
_LOCATIVE_RE = re.compile(rf" (?:{_alt(_LOCATIVE_PREPS)})(?: .*)?$")
_HANDLE_OF_RE = re.compile(r"^(?:handle|grip|handle part) of (?P<owner>.+)$")
_BY_HANDLE_RE = re.compile(r"^(?P<owner>.+?) (?:by|at) (?:its |the |his |her |their )?(?:handle|grip)$")
_POSSESSIVE_HANDLE_RE = re.compile(r"^(?P<owner>.+?)'s (?:handle|grip)$")


# ---------------------------------------------------------------------------- parsing
def normalise(text: str) -> str:
    """Lower case, punctuation to spaces (apostrophes and hyphens kept), politeness stripped."""
    t = text.lower().replace("\u2019", "'")
    t = re.sub(r"[^a-z0-9'\- ]+", " ", t)
    t = " ".join(t.split())
    changed = True
    while changed and t:
        changed = False
        for p in sorted(_POLITE_PREFIXES, key=len, reverse=True):
            if t == p or t.startswith(p + " "):
                t = t[len(p):].strip()
                changed = True
        for s in sorted(_POLITE_SUFFIXES, key=len, reverse=True):
            if t.endswith(" " + s):
                t = t[: -len(s) - 1].strip()
                changed = True
    # "get me the apple", "bring me the ..." -> drop the recipient
    t = re.sub(r"^((?:%s) )(?:me|us) " % _alt(_GRASP_VERBS + _PLACE_VERBS), r"\1", t)
    return t


def noun_phrase(text: str) -> str:
    """Bare noun phrase: leading determiners dropped ("the red marker pen" -> "red marker pen")."""
    words = text.split()
    while words and words[0] in _DETERMINERS:
        words = words[1:]
    return " ".join(words).strip(" '")


def kind_phrase(obj: str) -> str:
    """The phrase whose words give the kind: "handle of the spoon" -> "spoon handle",
    "bottle that is brown" -> "bottle"."""
    obj = _RELATIVE_RE.sub("", obj)
    m = _HANDLE_OF_RE.match(obj)
    return f"{noun_phrase(m['owner'])} handle" if m else obj


def _strip_locative(phrase: str) -> str:
    """'fork in the plate' -> 'fork'; keeps 'handle of the spoon' (of is not locative)."""
    return _LOCATIVE_RE.sub("", " " + phrase).strip() if phrase else phrase


def _object_phrase(raw: str, locative: bool) -> str:
    """Noun phrase of a grasped/carried object, handles spelled out as 'handle of X'."""
    # "pick the knife up by the handle": the particle sits between object and modifier
    phrase = noun_phrase(re.sub(r"\bup (?=(?:by|from|off|out of|at|in|on|with)\b)", "", raw))
    # Handles are checked before the locative strip, which would cut "spoon by its handle" to "spoon".
    m = _BY_HANDLE_RE.match(phrase) or _POSSESSIVE_HANDLE_RE.match(phrase) or _HANDLE_OF_RE.match(phrase)
    if m:
        owner = _strip_locative(m["owner"]) if locative else m["owner"]
        return f"handle of the {noun_phrase(owner)}"
    phrase = _strip_locative(phrase) if locative else phrase
    return noun_phrase(phrase.replace("'s ", " "))


def _fixture_handle(what: str) -> str | None:
    """'left closet door' / 'closet's left door' / 'door of the left closet' -> 'left closet handle'."""
    words = [w.removesuffix("'s").removesuffix("-hand") for w in noun_phrase(what).split()]
    words = [w for w in words if w not in {"of", "on", "handle", "knob"} and w not in _DETERMINERS]
    fixture = next((f for f in _FIXTURES if f in words or f + "s" in words), None)
    if fixture is None:
        return None
    if fixture == "door":  # "the door" alone: a door handle
        base = "door"
    else:
        base = fixture
    sides = [w for w in words if w in _SIDES]
    return " ".join([*sides[:1], base, "handle"])


def parse_instruction(text: str, kinds: KindTable | None = None) -> ParsedInstruction:
    """Parse one instruction; `InstructionError` (listing the understood forms) otherwise."""
    if not isinstance(text, str) or not text.strip():
        raise InstructionError(str(text), "the instruction is empty")
    try:
        check_instruction(text)  # the length limit
    except ValueError as exc:
        raise InstructionError(text.strip()[:60] + "...", str(exc)) from None
    kinds = kinds or KindTable.default()
    t = normalise(text)
    if not t:
        raise InstructionError(text, "nothing left after removing politeness words")

    m = _GRASP_THEN_POUR_RE.match(t)
    if m:
        vessel = _object_phrase(m["vessel"], locative=True)
        return _checked(text, ParsedInstruction("grasp-and-pour", vessel, noun_phrase(m["target"])))
    m = _POUR_RE.match(t)
    if m:
        return _checked(text, _pour(m["content"], m["vessel"], m["target"], kinds))
    m = _GRASP_THEN_PLACE_RE.match(t)
    if m:
        obj = _object_phrase(m["obj"], locative=True)
        return _checked(text, ParsedInstruction("pick-and-place", obj, noun_phrase(m["target"])))
    m = _OPEN_RE.match(t)
    if m:
        handle = _fixture_handle(m["what"])
        if handle is not None:
            return ParsedInstruction("pull-open", handle)
        if t.startswith("open"):
            raise InstructionError(text, f"'open' is understood for doors, closets and drawers, not {m['what']!r}")
    m = _PLACE_RE.match(t)
    if m:
        obj = _object_phrase(m["obj"], locative=False)
        return _checked(text, ParsedInstruction("pick-and-place", obj, noun_phrase(m["target"])))
    m = _GRASP_RE.match(t)
    if m:
        return _checked(text, ParsedInstruction("reach-and-grasp", _object_phrase(m["obj"], locative=True)))
    m = _VERBLESS_PLACE_RE.match(t)
    if m and len(m["obj"].split()) <= 4:  # a short object phrase, not a sentence with a verb we lack
        obj = _object_phrase(m["obj"], locative=False)
        return _checked(text, ParsedInstruction("pick-and-place", obj, noun_phrase(m["target"])))
    raise InstructionError(text, "no known verb pattern matched")


def _pour(content: str, vessel: str | None, target: str, kinds: KindTable) -> ParsedInstruction:
    """Carried object of a pour: the vessel ("the pepper" + "the bottle" -> "pepper bottle")."""
    content_np = noun_phrase(content)
    using = re.match(r"^(?P<target>.+?) (?:using|with) (?P<vessel>.+)$", target)
    if using and vessel is None:  # "pour pepper over the plate using the bottle"
        target, vessel = using["target"], using["vessel"]
    if vessel:
        vessel_np = noun_phrase(vessel)
        # A bare vessel ("the bottle") takes the content's name, as in the table's "the pepper bottle".
        carried = vessel_np if len(vessel_np.split()) > 1 or content_np in vessel_np else f"{content_np} {vessel_np}"
    elif kinds.is_vessel(content_np):  # "pour the pepper bottle onto ..."
        carried = content_np
    else:  # "pour the pepper onto ...": it comes from a bottle
        carried = f"{content_np} bottle"
    return ParsedInstruction("grasp-and-pour", carried.strip(), noun_phrase(target))


def _checked(text: str, parsed: ParsedInstruction) -> ParsedInstruction:
    if not parsed.obj or parsed.obj in {"it", "them", "that", "this"}:
        raise InstructionError(text, "it does not name the object to act on")
    if " and " in f" {parsed.obj} ":
        raise InstructionError(text, f"it joins actions in a way the rule planner does not follow ({parsed.obj!r})")
    if parsed.target is not None and (not parsed.target or parsed.target in {"it", "them", "there"}):
        raise InstructionError(text, "it does not name where the object goes")
    return parsed


# ---------------------------------------------------------------------------- planning
def _specs(kinds: tuple[str, ...], source: str) -> list[ConstraintSpec]:
    return [ConstraintSpec(kind=k, source=source) for k in kinds]  # type: ignore[arg-type]


@dataclass(frozen=True)
class RulePlanner:
    """Offline planner: `RulePlanner().plan("put the lemon in the bowl")` -> Plan. The image is unused."""

    kinds: KindTable = field(default_factory=KindTable.default)
    name: str = "rules"

    def parse(self, text: str) -> ParsedInstruction:
        return parse_instruction(text, self.kinds)

    def plan(self, text: str, image: Any = None) -> Plan:
        parsed = self.parse(text)
        return self.plan_parsed(parsed)

    def plan_parsed(self, parsed: ParsedInstruction) -> Plan:
        obj_kind = self.kinds.kind_of(kind_phrase(parsed.obj))
        if parsed.context in ("reach-and-grasp", "pull-open"):
            return Plan(
                context=parsed.context,
                prompts=Prompts(target=f"the {parsed.obj}"),
                grasp_constraints=_specs(obj_kind.constraints_for("grasp"), "gripper"),
                origin=self.name,
            )
        assert parsed.target is not None
        role = "pour" if parsed.context == "grasp-and-pour" else "carry"
        place = ["p2p"]
        if parsed.context == "pick-and-place" and obj_kind.oriented and self.kinds.is_oriented(parsed.target):
            place.append("par")  # both have a long axis: line them up
        return Plan(
            context=parsed.context,
            prompts=Prompts(target=f"the {parsed.target}", carried=f"the {parsed.obj}"),
            grasp_constraints=_specs(obj_kind.constraints_for(role), "gripper"),
            place_constraints=_specs(tuple(place), "carried"),
            origin=self.name,
        )
