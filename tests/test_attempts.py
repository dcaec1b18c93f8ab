"""Which attempts plan (``[grid] retry``, planners/attempts.py): the rounds, and the same feasible set both ways."""

import dataclasses

from types import SimpleNamespace

import numpy as np
import pytest

import planners.attempts as attempts_module
from planners.attempts import attempt_rounds, resolve_retry
from planners.config import Config, ConfigError, apply_overrides, config_from_dict
from planners.result import best_attempts
from planners.sweep import run_sweep
from made_results import made_result


def test_auto_retries_failed_points_on_a_cpu_and_plans_every_attempt_elsewhere():
    assert resolve_retry("auto", "cpu") == "failed"
    assert resolve_retry("auto", "gpu") == resolve_retry("auto", "tpu") == "all"
    assert resolve_retry("all", "cpu") == "all" and resolve_retry("failed", "gpu") == "failed"
    with pytest.raises(ValueError, match="modes: auto, all, failed"):
        resolve_retry("some", "cpu")


def test_rounds_plan_one_attempt_each_or_all_at_once():
    assert attempt_rounds(4, "failed") == [[0], [1], [2], [3]]
    assert attempt_rounds(4, "all") == [[0, 1, 2, 3]]
    assert attempt_rounds(1, "failed") == [[0]]


def test_a_bad_retry_mode_is_a_config_error():
    with pytest.raises(ConfigError, match="retry must be 'auto', 'all' or 'failed'"):
        config_from_dict({"grid": {"retry": "first"}})


def _fake_run(monkeypatch, feasible_rows, points, attempts, retry, converged_rows=None, keep="converged"):
    """plan_attempts with the planner replaced by a stand-in: a start's "state" is its row id, and
    ``feasible_rows[k]`` (A*B bools) says which rows of object k the judge finds feasible
    (``converged_rows[k]`` which converged; default: the feasible ones)."""
    calls, seen = [], []

    def fake_plan_rows(problems, rows, config, *, on_object, progress, pad_to_bucket, **_):
        calls.append({"objects": list(problems), "rows": rows.pose_index.copy(), "padded": pad_to_bucket})
        for j in range(len(problems)):
            on_object(j, SimpleNamespace(row=rows.pose_index[rows.object_index == j]),
                      {"compile_s": 0.0, "run_s": 1.0, "iterations": 10})
        progress(len(rows.pose_index), 10)
        return [], {"compile_s": 0.0, "run_s": 1.0, "iterations": 10, "pose_steps": 0, "compiles": 0, "batches": 1,
                    "devices": 1, "chunk": 64}

    def judge(k, states):
        flags = np.asarray(feasible_rows[k])[states.row]
        converged = flags if converged_rows is None else np.asarray(converged_rows[k])[states.row]
        return made_result(flags, converged, np.where(flags, 0.1, 0.0))

    monkeypatch.setattr(attempts_module, "plan_rows", fake_plan_rows)
    config = Config().replace(grid=dataclasses.replace(Config().grid, attempts=attempts, keep=keep))
    starts = [SimpleNamespace(palm_pos=np.zeros((attempts * b, 3)), palm_rot=np.zeros((attempts * b, 3, 3))) for b in points]
    out, timing = attempts_module.plan_attempts(
        [f"object {k}" for k in range(len(points))], starts, points, judge, config, retry=retry,
        on_object=lambda k, result, planned, t: seen.append((k, planned.copy(), t["rows"])),
        progress=lambda done, total, steps: None)
    return calls, seen, out, timing


def test_failed_rounds_replan_only_points_without_a_feasible_attempt(monkeypatch):
    # object 0 (2 points): both feasible at attempt 0; object 1 (3 points): point 0 at attempt 1,
    # point 1 at attempt 2, point 2 never
    feasible = [[True, True, False, False, False, False],
                [False, False, False, True, False, False, False, True, False]]
    calls, seen, out, timing = _fake_run(monkeypatch, feasible, [2, 3], 3, "failed")
    assert [call["objects"] for call in calls] == [["object 0", "object 1"], ["object 1"], ["object 1"]]
    np.testing.assert_array_equal(calls[0]["rows"], [0, 1, 0, 1, 2])  # attempt 0 of every point
    np.testing.assert_array_equal(calls[1]["rows"], [3, 4, 5])  # attempt 1 of object 1's three points
    np.testing.assert_array_equal(calls[2]["rows"], [7, 8])  # attempt 2 of points 1 and 2
    assert [call["padded"] for call in calls] == [False, True, True]
    assert [(k, rows) for k, _, rows in seen] == [(0, 2), (1, 8)]  # each object once, when it is complete
    np.testing.assert_array_equal(seen[0][1], [True, True, False, False, False, False])
    np.testing.assert_array_equal(out[1][1], [True, True, True, True, True, True, False, True, True])
    assert timing["rows"] == 10 and timing["rounds"] == 3 and timing["retry"] == "failed"
    kept = best_attempts(out[1][0], 3, out[1][1])
    np.testing.assert_array_equal(kept.attempt, [1, 2, 0])
    np.testing.assert_array_equal(kept.feasible, [True, True, False])


@pytest.mark.parametrize("keep", ["converged", "quality"])
def test_failed_rounds_go_on_past_an_unconverged_feasible_attempt_when_converged_ones_are_kept(monkeypatch, keep):
    # one object, 2 points, 3 attempts: point 0 feasible but unconverged at attempt 0, feasible and
    # converged at attempt 1; point 1 feasible and converged at attempt 0
    feasible = [[True, True, True, False, False, False]]
    converged = [[False, True, True, False, False, False]]
    calls, _, out, _ = _fake_run(monkeypatch, feasible, [2], 3, "failed", converged, keep)
    kept = best_attempts(out[0][0], 3, out[0][1], keep)
    if keep == "converged":  # point 0 plans attempt 1 (and then stops): its kept grasp converged
        assert len(calls) == 2
        np.testing.assert_array_equal(calls[1]["rows"], [2])
        np.testing.assert_array_equal(kept.attempt, [1, 0])
        np.testing.assert_array_equal(kept.converged, [True, True])
    else:  # both points are done after attempt 0
        assert len(calls) == 1
        np.testing.assert_array_equal(kept.attempt, [0, 0])
    np.testing.assert_array_equal(kept.feasible, [True, True])


def test_all_plans_every_attempt_in_one_round(monkeypatch):
    feasible = [[True, True, False, False, False, False]]
    calls, seen, out, timing = _fake_run(monkeypatch, feasible, [2], 3, "all")
    assert len(calls) == 1 and not calls[0]["padded"]
    np.testing.assert_array_equal(calls[0]["rows"], np.arange(6))
    assert out[0][1].all() and timing["rows"] == 6 and timing["rounds"] == 1 and seen[0][2] == 6


@pytest.mark.slow
def test_all_mode_through_a_sweep():
    config = apply_overrides(Config(), poses=9, max_steps=50)
    sweep = run_sweep("dora", "sphere", config.replace(grid=dataclasses.replace(config.grid, retry="all", attempts=4)),
                      progress=False)
    result, summary = sweep.result, sweep.summary
    assert result.attempt_planned.shape == (9, 4) and result.attempt_planned.all()
    assert summary["timing"]["rows_planned"] == 36 and summary["timing"]["retry"] == "all"
    np.testing.assert_array_equal(result.feasible, result.attempt_feasible.any(axis=1))
    rates = summary["feasible_rate_within_attempts"]
    assert rates == sorted(rates) and rates[-1] == pytest.approx(summary["feasible_rate"])
    assert summary["points_planned_by_attempt"] == [9, 9, 9, 9]
