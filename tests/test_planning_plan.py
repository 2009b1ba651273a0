"""Plan schema: validation messages name the field; JSON round trip; ground truth from the table."""

import json

import pytest

from langservo.geometry.spec import ConstraintSpec
from langservo.planning import Plan, PlanValidationError, Prompts
from langservo.tasktable import get_task, load_tasks


def _pp(**overrides):
    data = {
        "context": "pick-and-place",
        "prompts": {"carried": "the lemon", "target": "the bowl"},
        "grasp_constraints": [{"kind": "p2p", "source": "gripper", "target": "target"}],
        "place_constraints": [{"kind": "p2p", "source": "carried", "target": "target"}],
    }
    data.update(overrides)
    return data


def test_json_round_trip_for_every_table_row():
    for row in load_tasks():
        plan = Plan.from_task_row(row)
        again = Plan.from_json(plan.to_json())
        assert again == plan
        data = json.loads(plan.to_json())
        for key in ("context", "prompts", "grasp_constraints", "place_constraints", "primitive", "interaction"):
            assert key in data
        assert all(set(c) == {"kind", "source", "target"} for c in data["grasp_constraints"])


def test_from_task_row_matches_the_row():
    row = get_task("gp01")
    plan = Plan.from_task_row(row)
    assert plan.context == "grasp-and-pour" and plan.interaction == "object-object"
    assert plan.prompts == Prompts(target="the plate", carried="the pepper bottle")
    assert plan.grasp_kinds == {"p2l", "p2p"} and plan.place_kinds == {"p2p"}
    assert all(s.source == "carried" for s in plan.place_constraints)
    assert plan.primitive == "pour"
    assert Plan.from_task_row(get_task("rg01")).primitive == "grasp_lift"
    assert Plan.from_task_row(get_task("po01")).primitive == "pull"
    assert Plan.from_task_row(get_task("pp01")).primitive == "place"


def test_defaults_derived_and_bare_kind_names_accepted():
    plan = Plan.from_dict({"context": "reach-and-grasp", "prompts": {"target": "the apple", "carried": ""},
                           "grasp_constraints": "p2p par"})
    assert plan.interaction == "object-gripper" and plan.prompts.carried is None
    assert plan.grasp_constraints == [ConstraintSpec("p2p"), ConstraintSpec("par")]
    assert Plan.from_dict(_pp(place_constraints=["p2p"])).place_constraints[0].source == "carried"


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"context": "juggle"}, "context"),
        ({"prompts": {"carried": None, "target": "the bowl"}}, "prompts.carried"),
        ({"prompts": {"carried": "the lemon", "target": "  "}}, "prompts.target"),
        ({"prompts": {"carried": 3, "target": "the bowl"}}, "prompts.carried"),
        ({"grasp_constraints": [{"kind": "p3p"}]}, "grasp_constraints[0]"),
        ({"grasp_constraints": []}, "grasp_constraints"),
        ({"grasp_constraints": "p2p p2p"}, "grasp_constraints[1]"),
        ({"grasp_constraints": {"kind": "p2p"}}, "grasp_constraints"),
        ({"place_constraints": []}, "place_constraints"),
        ({"place_constraints": [{"kind": "p2p", "source": "gripper"}]}, "place_constraints[0].source"),
        ({"primitive": "pour"}, "primitive"),
        ({"interaction": "object-gripper"}, "interaction"),
        ({"prompts": None}, "prompts"),
    ],
)
def test_validation_names_the_field(overrides, field):
    with pytest.raises(PlanValidationError) as exc:
        Plan.from_dict(_pp(**overrides))
    assert exc.value.field == field
    assert str(exc.value).startswith(field + ":")


def test_object_gripper_plans_carry_nothing():
    with pytest.raises(PlanValidationError, match="prompts.carried"):
        Plan(context="reach-and-grasp", prompts=Prompts("the apple", carried="the lemon"),
             grasp_constraints=[ConstraintSpec("p2p")])
    with pytest.raises(PlanValidationError, match="place_constraints"):
        Plan(context="pull-open", prompts=Prompts("the drawer handle"), grasp_constraints=[ConstraintSpec("p2p")],
             place_constraints=[ConstraintSpec("p2p", source="carried")])


def test_bad_json_is_a_validation_error():
    with pytest.raises(PlanValidationError, match="not valid JSON"):
        Plan.from_json("{context: ")
    with pytest.raises(PlanValidationError, match="expected a JSON object"):
        Plan.from_json("[1, 2]")
    with pytest.raises(PlanValidationError, match="context: missing"):
        Plan.from_json("{}")


def test_an_instruction_over_the_length_limit_is_refused_by_every_planner():
    """Issue 21 item 8: a 12 KB instruction was planned with the whole text as the target prompt."""
    from langservo.planning import LLMPlanner, LLMSettings, RulePlanner

    text = "grasp the " + "very " * 2400 + "red apple"
    with pytest.raises(ValueError, match="characters long, over the limit of 300"):
        RulePlanner().plan(text)
    llm = LLMPlanner(LLMSettings.resolve(base_url="http://127.0.0.1:9/v1", env={}), fallback="rules")
    with pytest.raises(ValueError, match="over the limit of 300"):
        llm.plan(text)  # refused before any request, and not handed to the fallback
    with pytest.raises(PlanValidationError, match="prompts.target: 130 characters"):
        Plan("reach-and-grasp", Prompts(target="x" * 130), [ConstraintSpec("p2p", "gripper", "target")])


def test_the_carried_object_cannot_be_its_own_container(capsys):
    """"put the lemon in the lemon" was planned with the lemon carried into itself."""
    from langservo.cli import main
    from langservo.planning import RulePlanner

    with pytest.raises(PlanValidationError, match="the carried object 'the lemon' is also the target"):
        RulePlanner().plan("put the lemon in the lemon")
    data = Plan.from_task_row(get_task("pp02")).to_dict()
    data["prompts"] = {"carried": "the Lemon", "target": "the  lemon"}
    with pytest.raises(PlanValidationError, match="prompts.carried"):
        Plan.from_dict(data)
    assert main(["plan", "put the lemon in the lemon"]) == 1
    assert "is also the target" in capsys.readouterr().err
