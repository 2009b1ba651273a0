"""plan-eval: scoring against the task table, per-row layout, JSON/markdown output, CLI."""

import json

import pytest

from langservo.cli import main
from langservo.planning import Plan, RulePlanner, load_reworded, plan_eval
from langservo.tasktable import get_task, load_tasks


def test_rule_planner_scores(capsys):
    report = plan_eval(RulePlanner())
    assert report.accuracy == 1.0 and report.prompt_accuracy == 1.0
    assert report.reworded_accuracy >= 0.9
    assert len(report.tasks) == 46 and len(report.reworded) == len(load_reworded()) >= 92
    assert [r.table_row for r in report.rows] == list(range(1, 13))
    assert sum(r.targets for r in report.rows) == 46
    row2 = report.rows[1]
    assert row2.paper_row_acc == pytest.approx(0.727) and row2.targets == 11
    assert report.paper_accuracy == pytest.approx(sum(r.paper_row_acc for r in load_tasks()) / 46)


class _Broken:
    """Right for reach-and-grasp, says p2p for everything else, and cannot parse pour tasks."""

    name = "broken"

    def plan(self, text, image=None):
        row = next(r for r in load_tasks() if r.task_text == text)
        if row.context == "grasp-and-pour":
            raise ValueError("cannot plan this\nsecond line")
        plan = Plan.from_task_row(row)
        if row.context != "reach-and-grasp":
            plan = Plan.from_dict({**plan.to_dict(), "grasp_constraints": ["p2p"], "place_constraints":
                                   ["p2p"] if row.prompt_carried else []})
        return plan


def test_scoring_counts_wrong_and_failed_plans():
    report = plan_eval(_Broken(), reworded=[])
    wrong = {t.id for t in report.tasks if not t.correct}
    # p2p-only is right where the table says p2p/p2p (pp01-pp03, pp05-pp09); wrong elsewhere
    assert wrong == {"pp04", "pp10", "pp11", "po01", "po02", "po03", "gp01"}
    assert report.accuracy == pytest.approx(39 / 46)
    failed = next(t for t in report.tasks if t.id == "gp01")
    assert failed.predicted is None and failed.error == "cannot plan this"
    by_row = {r.table_row: r for r in report.rows}
    assert by_row[6].correct == 3 and by_row[6].accuracy == 0.75 and by_row[12].accuracy == 0.0
    text = report.to_markdown()
    assert "| 6 | pick-and-place | par p2p; p2p | 4 | 0.750 | 0.875 | - |" in text
    assert "gp01" in text and "cannot plan this" in text


def test_image_provider_is_used():
    seen = []

    class Recorder(RulePlanner):
        def plan(self, text, image=None):
            seen.append(image)
            return super().plan(text, image)

    plan_eval(Recorder(), tasks=[get_task("rg01")], reworded=[], image_for=lambda row: f"img-{row.id}")
    assert seen == ["img-rg01"]
    with pytest.raises(ValueError, match="no tasks"):
        plan_eval(RulePlanner(), tasks=[])


def test_cli_plan_and_plan_eval(capsys, tmp_path):
    assert main(["plan", "put the lemon in the bowl"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["context"] == "pick-and-place"
    assert out["prompts"] == {"carried": "the lemon", "target": "the bowl"}
    assert out["grasp_constraints"] == [{"kind": "p2p", "source": "gripper", "target": "target"}]
    assert out["place_constraints"] == [{"kind": "p2p", "source": "carried", "target": "target"}]

    assert main(["plan", "dance a jig"]) == 1
    assert "understands" in capsys.readouterr().err
    assert main(["plan", "grasp the apple", "--image", str(tmp_path / "none.png")]) == 1
    assert "does not exist" in capsys.readouterr().err

    kinds = tmp_path / "kinds.json"
    kinds.write_text(json.dumps({"nouns": {"gizmo": "long"}}))
    assert main(["plan", "grasp the gizmo", "--kinds", str(kinds)]) == 0
    assert json.loads(capsys.readouterr().out)["grasp_constraints"][0]["kind"] == "l2l"

    assert main(["plan-eval", "--planner", "rules", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["accuracy"] == 1.0 and data["reworded_accuracy"] >= 0.9
    assert len(data["rows"]) == 12 and {"table_row", "accuracy", "paper_row_acc"} <= set(data["rows"][0])
    assert len(data["tasks"]) == 46

    assert main(["plan-eval"]) == 0
    text = capsys.readouterr().out
    assert "| Row | Context | Constraints (paper) | Targets | Accuracy | GPT-4o (paper) | Reworded |" in text
    assert text.count("\n| ") >= 13
