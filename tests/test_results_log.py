import json

import numpy as np
import pytest

from langservo.pipeline.results import AttemptLog, write_json_atomic


def test_log_appends_and_resumes(tmp_path):
    path = tmp_path / "results.json"
    log = AttemptLog(path)
    log.append({"task": "rg01", "perception": "oracle", "attempt": 0, "success": False, "reason": "diverged",
                "final_error": np.array([1.5, 2.0])})
    log.append({"task": "rg01", "perception": "oracle", "attempt": 1, "success": True, "reason": "ok"})
    again = AttemptLog(path)
    assert again.successes("rg01", "oracle") == [False, True]
    assert again.successes("rg01", "model") == []
    assert json.loads(path.read_text())[0]["final_error"] == [1.5, 2.0]
    assert not list(tmp_path.glob(".results.json.*"))  # no temp files left behind


def test_log_refuses_incomplete_records_and_bad_files(tmp_path):
    log = AttemptLog(tmp_path / "results.json")
    with pytest.raises(ValueError, match="lacks"):
        log.append({"task": "rg01"})
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="move it away"):
        AttemptLog(bad)
    write_json_atomic(bad, {"a": 1})
    with pytest.raises(ValueError, match="list of attempts"):
        AttemptLog(bad)
