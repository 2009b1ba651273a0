import json
import os

import numpy as np
import pytest

from langservo.pipeline.results import AttemptLog, RunFolderError, write_json_atomic


def _rec(task="rg01", attempt=1, success=True, **extra):
    return {"task": task, "perception": "oracle", "attempt": attempt, "success": success, "reason": "r", **extra}


def test_log_appends_and_resumes(tmp_path):
    log = AttemptLog.for_folder(tmp_path)
    log.append({"task": "rg01", "perception": "oracle", "attempt": 0, "success": False, "reason": "diverged",
                "final_error": np.array([1.5, 2.0])})
    log.append({"task": "rg01", "perception": "oracle", "attempt": 1, "success": True, "reason": "ok"})
    again = AttemptLog.for_folder(tmp_path)
    assert again.successes("rg01", "oracle") == [False, True]
    assert again.successes("rg01", "model") == []
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["final_error"] == [1.5, 2.0] and len(lines) == 2
    assert not list(tmp_path.glob(".results.*"))  # no temp files left behind


def test_log_refuses_incomplete_records_and_bad_files(tmp_path):
    log = AttemptLog.for_folder(tmp_path)
    with pytest.raises(ValueError, match="lacks"):
        log.append({"task": "rg01"})
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "results.json").write_text("{not json")
    with pytest.raises(RunFolderError, match="move it away"):
        AttemptLog.for_folder(bad)
    write_json_atomic(bad / "results.json", {"a": 1})
    with pytest.raises(RunFolderError, match="list of attempts"):
        AttemptLog.for_folder(bad)


def test_an_append_never_rewrites_earlier_lines(tmp_path):
    """Issue 21 item 1: the log was read once and rewritten whole, so a second writer truncated it."""
    log = AttemptLog.for_folder(tmp_path)
    log.append(_rec("rg04"))
    other = AttemptLog.for_folder(tmp_path)  # a second reader/writer that has not seen later appends
    log.append(_rec("rg05"))
    other.append(_rec("rg06"))
    assert [r["task"] for r in AttemptLog.for_folder(tmp_path).records] == ["rg04", "rg05", "rg06"]


def test_a_torn_last_line_is_dropped_and_cut_before_the_next_append(tmp_path):
    log = AttemptLog.for_folder(tmp_path)
    log.append(_rec("rg01"))
    log.append(_rec("rg02"))
    path = tmp_path / "results.jsonl"
    with open(path, "ab") as fh:  # a kill in the middle of writing the third attempt
        fh.write(b'{"task": "rg03", "perception": "ora')
    again = AttemptLog.for_folder(tmp_path)
    assert [r["task"] for r in again.records] == ["rg01", "rg02"]
    again.append(_rec("rg04"))
    assert [json.loads(x)["task"] for x in path.read_text().splitlines()] == ["rg01", "rg02", "rg04"]
    # a last record written but for its newline is kept, and the next line starts after it
    with open(path, "rb+") as fh:
        fh.seek(-1, os.SEEK_END)
        fh.truncate()
    kept = AttemptLog.for_folder(tmp_path)
    assert len(kept.records) == 3
    kept.append(_rec("rg05"))
    assert [r["task"] for r in AttemptLog.for_folder(tmp_path).records] == ["rg01", "rg02", "rg04", "rg05"]


def test_a_damaged_line_before_the_last_is_an_error_naming_file_and_line(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text(json.dumps(_rec("rg01")) + "\n{oops\n" + json.dumps(_rec("rg02")) + "\n")
    with pytest.raises(RunFolderError, match=r"results.jsonl: line 2 is not JSON.*move it away"):
        AttemptLog.for_folder(tmp_path)


@pytest.mark.parametrize("content, what", [
    ('[{"task": "rg01", "perception": "ora', "not valid JSON"),      # truncated
    ("[{}]", "attempt 1 lacks attempt, perception, reason, success, task"),
    ('{"task": "rg01"}', "list of attempts, found a dict"),
    ('[{"task": "rg01", "perception": "oracle", "attempt": "1", "success": true, "reason": "r"}]',
     "attempt='1', which should be of type int"),
    ('[{"task": "rg01", "perception": "oracle", "attempt": 1, "success": "yes", "reason": "r"}]',
     "success='yes', which should be of type bool"),
    ("[3]", "attempt 1 is a int"),
])
def test_a_damaged_results_json_is_one_clear_line(tmp_path, capsys, content, what):
    """Issue 21 item 5: a truncated file, `[{}]`, a dict or a wrong type gave a traceback."""
    from langservo.cli import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "results.json").write_text(content)
    assert main(["suite", "--merge", str(run), "--out", str(tmp_path / "merged")]) == 2
    err = capsys.readouterr().err
    assert what in err and str(run / "results.json") in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and "restore it from a copy" in err
    assert main(["suite", "--tasks", "rg01", "--out", str(run)]) == 2  # a resume stops the same way
    err = capsys.readouterr().err
    assert what in err and "Traceback" not in err


def test_older_results_json_folders_are_read_and_migrated_on_the_first_append(tmp_path):
    write_json_atomic(tmp_path / "results.json", [_rec("rg01", success=False), _rec("rg01", 2)])
    log = AttemptLog.for_folder(tmp_path)
    assert log.successes("rg01", "oracle") == [False, True]
    assert not (tmp_path / "results.jsonl").exists()  # reading changes nothing
    log.append(_rec("rg02"))
    assert [r["task"] for r in AttemptLog.for_folder(tmp_path).records] == ["rg01", "rg01", "rg02"]


def test_committed_runs_in_the_older_format_still_read():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "docs" / "results" / "runs" / "heldout-23a1edf" / "model-s3"
    assert len(AttemptLog.for_folder(folder).records) > 40
