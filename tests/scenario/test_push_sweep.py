"""Push sweep (services/scenario/push_sweep.py, issue 17): directions and the table, without walking
(a sweep is ~100 walks; `make push-sweep` runs it)."""

import numpy as np

from services.scenario import push_sweep as ps


def test_sideways_directions_follow_the_stance_foot():
    np.testing.assert_array_equal(ps.direction_vector("toward_stance", 0), [0.0, 1.0])  # left stance: +y
    np.testing.assert_array_equal(ps.direction_vector("away_from_stance", 0), [0.0, -1.0])
    np.testing.assert_array_equal(ps.direction_vector("toward_stance", 1), [0.0, -1.0])
    np.testing.assert_array_equal(ps.direction_vector("forward", 1), [1.0, 0.0])


def test_table_judges_the_goal_per_direction():
    r = {"fixed": {"away_from_stance": {"survived_Ns": 30.0, "failed_Ns": 32.0, "lower_bound": False}},
         "adjust_tube": {"away_from_stance": {"survived_Ns": 61.0, "failed_Ns": 63.0, "lower_bound": False}}}
    md = ps.table(r)
    assert "| away_from_stance | 30.0 (falls at 32.0) | 61.0 (falls at 63.0) | >= 60.0: " in md
    assert "adjust + tube replans: met" in md
    r["adjust_tube"]["away_from_stance"]["survived_Ns"] = 45.0
    assert "adjust + tube replans: not met" in ps.table(r)
