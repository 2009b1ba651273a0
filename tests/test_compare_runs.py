"""bench/compare_runs.py: attempts keyed by (task, perception, attempt); timing fields never count."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("compare_runs", REPO / "bench" / "compare_runs.py")
compare_runs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_runs)


def _write(folder: Path, records: list[dict]) -> Path:
    (folder / "workers").mkdir(parents=True)
    (folder / "workers" / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return folder


def _record(task: str, success: bool, **extra) -> dict:
    return {"task": task, "perception": "oracle", "attempt": 1, "success": success, "reason": "done",
            "duration_s": 1.0, "stages": [{"name": "grasp", "duration_s": 2.0, "servo": {"iterations": 10}}],
            **extra}


def test_identical_runs_differ_only_in_timing(tmp_path, capsys):
    a = _write(tmp_path / "a", [_record("rg01", True), _record("pp01", False)])
    slower = [_record("rg01", True, duration_s=9.0, commit="abc"), _record("pp01", False)]
    slower[0]["stages"][0]["duration_s"] = 7.5
    b = _write(tmp_path / "b", slower)
    assert compare_runs.main([str(a), str(b)]) == 0
    assert "outcomes differing: 0; records differing beyond timing: 0" in capsys.readouterr().out


def test_an_outcome_or_a_field_that_changed_is_reported(tmp_path, capsys):
    a = _write(tmp_path / "a", [_record("rg01", True), _record("pp01", False)])
    changed = [_record("rg01", False, reason="lost"), _record("pp01", False)]
    changed[1]["stages"][0]["servo"]["iterations"] = 11
    b = _write(tmp_path / "b", changed)
    assert compare_runs.main([str(a), str(b), "--fields"]) == 1
    out = capsys.readouterr().out
    assert "outcome ('rg01', 'oracle', 1): True -> False (lost)" in out
    assert ".stages[0].servo.iterations: 10 -> 11" in out
    assert "outcomes differing: 1; records differing beyond timing: 2" in out


def test_a_folder_without_results_is_a_clear_error(tmp_path):
    import pytest

    with pytest.raises(SystemExit, match="no results.jsonl"):
        compare_runs.load_attempts(tmp_path)
