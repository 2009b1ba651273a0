"""Rule planner: parsing, kind table, ground truth for all 46 task texts, rewordings."""

import json

import pytest

from langservo.geometry.spec import ConstraintSpec
from langservo.planning import (
    InstructionError,
    KindTable,
    ObjectKind,
    Plan,
    RulePlanner,
    UnknownObjectError,
    load_reworded,
    parse_instruction,
    plan_matches,
)
from langservo.tasktable import get_task, load_tasks


@pytest.fixture(scope="module")
def planner():
    return RulePlanner()


def test_reproduces_every_table_row_including_prompts(planner):
    for row in load_tasks():
        plan = planner.plan(row.task_text)
        truth = Plan.from_task_row(row)
        assert plan_matches(plan, row), (row.id, plan)
        assert plan.prompts == truth.prompts, row.id
        assert plan.interaction == truth.interaction and plan.primitive == truth.primitive


def test_reworded_file_has_two_per_row_and_rule_accuracy_meets_target(planner):
    reworded = load_reworded()
    ids = [r.id for r in reworded]
    assert {r.id for r in load_tasks()} == set(ids)
    assert all(ids.count(i) >= 2 for i in set(ids)) and len(reworded) >= 92
    assert len({r.text.lower() for r in reworded} & {r.task_text for r in load_tasks()}) == 0
    correct = 0
    for r in reworded:
        try:
            correct += plan_matches(planner.plan(r.text), get_task(r.id))
        except ValueError:
            pass
    assert correct / len(reworded) >= 0.9


@pytest.mark.parametrize(
    "text, context, obj, target",
    [
        ("Please grasp the apple.", "reach-and-grasp", "apple", None),
        ("could you pick the lemon up for me", "reach-and-grasp", "lemon", None),
        ("get me a red marker pen", "reach-and-grasp", "red marker pen", None),
        ("grab the fork lying in the bowl", "reach-and-grasp", "fork", None),
        ("grasp the spoon by its handle", "reach-and-grasp", "handle of the spoon", None),
        ("grasp the screwdriver's handle", "reach-and-grasp", "handle of the screwdriver", None),
        ("put the lemon into a bowl", "pick-and-place", "lemon", "bowl"),
        ("place the carrot on top of the plate", "pick-and-place", "carrot", "plate"),
        ("pick up the tea bag and then drop it into the white mug", "pick-and-place", "tea bag", "white mug"),
        ("open the left closet door", "pull-open", "left closet handle", None),
        ("pull open the right door of the closet", "pull-open", "right closet handle", None),
        ("open the drawer", "pull-open", "drawer handle", None),
        ("pull the top drawer out", "pull-open", "top drawer handle", None),
        ("pour the pepper onto the plate", "grasp-and-pour", "pepper bottle", "plate"),
        ("pour the pepper from the bottle onto the plate", "grasp-and-pour", "pepper bottle", "plate"),
        ("pour the water from the green bottle into the bowl", "grasp-and-pour", "green bottle", "bowl"),
        ("pick up the pepper bottle and pour it over the plate", "grasp-and-pour", "pepper bottle", "plate"),
        ("pour pepper over the plate using the bottle", "grasp-and-pour", "pepper bottle", "plate"),
        ("pick the kitchen knife up by the handle", "reach-and-grasp", "handle of the kitchen knife", None),
        ("grip the screwdriver at its handle", "reach-and-grasp", "handle of the screwdriver", None),
        ("grab hold of the banana", "reach-and-grasp", "banana", None),
        ("move the carrot over to the plate", "pick-and-place", "carrot", "plate"),
        ("the lemon into the bowl", "pick-and-place", "lemon", "bowl"),
        ("open the closet's right-hand door", "pull-open", "right closet handle", None),
        ("slide the drawer open", "pull-open", "drawer handle", None),
    ],
)
def test_parse_forms(text, context, obj, target):
    parsed = parse_instruction(text)
    assert (parsed.context, parsed.obj, parsed.target) == (context, obj, target)


@pytest.mark.parametrize("text", ["", "   ", "dance a jig", "open the bottle", "grasp the", "put it in the bowl"])
def test_unknown_phrasing_lists_understood_forms(planner, text):
    with pytest.raises(InstructionError) as exc:
        planner.plan(text)
    message = str(exc.value)
    assert "understands" in message and "put | place" in message and "pour the CONTENT" in message


def test_constraints_follow_object_kind(planner):
    kinds = lambda text: (sorted(planner.plan(text).grasp_kinds), sorted(planner.plan(text).place_kinds))  # noqa: E731
    assert kinds("grasp the orange") == (["p2p"], [])
    assert kinds("grasp the toothbrush") == (["p2p", "par"], [])
    assert kinds("grasp the broom") == (["l2l"], [])
    assert kinds("grasp the wine bottle") == (["p2l"], [])
    assert kinds("grasp the handle of the wardrobe door") == (["l2l", "p2p"], [])
    # par on placing only when both the carried object and the target have a long axis
    assert kinds("put the pencil in the pencil case") == (["p2p", "par"], ["p2p", "par"])
    assert kinds("put the pencil in the bowl") == (["p2p", "par"], ["p2p"])
    assert kinds("put the apple in the long basket") == (["p2p"], ["p2p"])
    assert kinds("pour the juice from the glass into the bowl") == (["p2l", "p2p"], ["p2p"])


def test_kind_table_longest_match_and_extension():
    table = KindTable.default()
    assert table.kind_of("the red pepper").name == "round"
    assert table.kind_of("pepper bottle").name == "bottle"
    assert table.kind_of("medicine bottle").name == "small-bottle"
    assert table.kind_of("glass cup").name == "tall-glass"
    assert table.kind_of("plastic cup").name == "cup"
    assert table.kind_of("forks").name == "elongated"
    assert table.kind_of("can of red soda").name == "cylinder"  # rightmost known noun when the end is unknown
    assert table.kind_of("gizmo").name == "compact"  # unknown -> default (p2p)
    strict = KindTable(kinds=table.kinds, nouns=table.nouns, default_kind=None)
    with pytest.raises(UnknownObjectError, match="gizmo"):
        strict.kind_of("the gizmo")
    bigger = table.extended([ObjectKind("ring", ("p2l", "par"), description="rings")], {"gizmo": "ring"})
    assert bigger.kind_of("gizmo").grasp == ("p2l", "par")
    assert table.kind_of("gizmo").name == "compact"  # the original is unchanged
    plan = RulePlanner(kinds=bigger).plan("grasp the gizmo")
    assert plan.grasp_constraints == [ConstraintSpec("p2l"), ConstraintSpec("par")]


def test_kind_table_from_file(tmp_path):
    path = tmp_path / "kinds.json"
    path.write_text(json.dumps({"kinds": {"stick-ish": {"grasp": ["l2l"], "oriented": True}},
                                "nouns": {"baguette": "stick-ish"}, "oriented_modifiers": ["skinny"]}))
    table = KindTable.from_file(path)
    assert table.kind_of("the baguette").grasp == ("l2l",)
    assert table.is_oriented("skinny bowl")
    path.write_text(json.dumps({"nouns": {"baguette": "nope"}}))
    with pytest.raises(ValueError, match="unknown kind 'nope'"):
        KindTable.from_file(path)
    path.write_text(json.dumps({"kinds": {"bad": {"grasp": ["p9p"]}}}))
    with pytest.raises(ValueError, match="unknown constraint 'p9p'"):
        KindTable.from_file(path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        KindTable.from_file(tmp_path / "missing.json")
