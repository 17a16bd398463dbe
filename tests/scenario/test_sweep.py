"""The seed sweep's parsing (the walks themselves are exercised by test_scenario_walk.py)."""

import pytest

from services.scenario import sweep


def test_parse_seeds_ranges_and_lists():
    assert sweep.parse_seeds("1-4,7") == [1, 2, 3, 4, 7]
    assert sweep.parse_seeds("3") == [3]


def test_parse_seeds_rejects_garbage():
    with pytest.raises(ValueError):
        sweep.parse_seeds("a-b")


def test_result_line_is_the_one_inproc_prints():
    line = "fell=True at 6.73  touchdowns=6/10  plans=7  fallbacks=0  qp_failures=0  wall 20.1 s"
    m = sweep._RESULT.search(line)
    assert m and m.group(1) == "True" and m.group(3) == "6" and m.group(4) == "10"


def test_run_one_reads_a_real_inproc_walk():
    """The sweep parses what `services.scenario.inproc` prints: a short walk, end to end."""
    r = sweep.run_one(3, ["--steps", "2", "--step-length", "0.3", "--duration", "3.5"])
    assert "error" not in r, r
    assert r == {"seed": 3, "fell": False, "fell_t": "None", "touchdowns": 2, "steps": 2}
