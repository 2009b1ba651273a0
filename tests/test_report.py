import json

from langservo.pipeline.report import markdown_table, summarize, write_report
from langservo.pipeline.results import AttemptLog


def _log(tmp_path):
    log = AttemptLog.for_folder(tmp_path)
    for task, mode, outcomes in [
        ("rg01", "oracle", [True]),
        ("rg02", "oracle", [False, True]),
        ("rg01", "classical", [False, False, False]),
    ]:
        for k, ok in enumerate(outcomes):
            log.append({"task": task, "perception": mode, "attempt": k, "success": ok,
                        "reason": "ok" if ok else "lost"})
    return log


def test_summary_scores_rows_and_modes(tmp_path):
    summary = summarize(_log(tmp_path), planner_row_acc={1: 1.0})
    assert summary["modes"]["oracle"]["average_success"] == 0.75
    assert summary["modes"]["oracle"]["row_success"] == {"1": 0.75}
    assert summary["modes"]["classical"]["average_success"] == 0.0
    assert len(summary["modes"]["oracle"]["tasks"]["rg02"]["attempts"]) == 2
    table = markdown_table(summary)
    assert table.count("\n") == 2 + 12 + 1  # header, 12 paper rows, average
    assert "| reach-and-grasp | apple" in table and "75%" in table


def test_report_files(tmp_path):
    paths = write_report(_log(tmp_path), tmp_path / "docs")
    assert json.loads(paths["json"].read_text())["modes"]["oracle"]["targets_run"] == 2
    assert paths["chart"].stat().st_size > 1000
    assert "Paper CLIPU2Net" in paths["markdown"].read_text()
