import pytest

from langservo.pipeline.scoring import attempts_needed, average, row_rates, target_score
from langservo.tasktable import load_tasks


@pytest.mark.parametrize(
    "attempts, score",
    [([True], 1.0), ([False, True], 0.5), ([False, False, True], 0.0), ([False] * 3, 0.0), ([], 0.0)],
)
def test_papers_three_attempt_scoring(attempts, score):
    assert target_score(attempts) == score


def test_attempts_needed_stops_after_success_or_three():
    assert attempts_needed([]) == 3
    assert attempts_needed([False]) == 2
    assert attempts_needed([False, True]) == 0
    assert attempts_needed([False, False, False]) == 0
    assert attempts_needed([], max_attempts=1) == 1


def test_row_rates_average_over_targets_of_a_row():
    rows = load_tasks()
    scores = {"rg01": 1.0, "rg02": 0.5, "rg12": 0.0}
    rates = row_rates(rows, scores)
    assert rates == {1: 0.75, 2: 0.0}
    assert average(scores) == pytest.approx(0.5)
    assert average({}) == 0.0
