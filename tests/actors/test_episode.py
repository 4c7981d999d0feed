"""The one summary of a controller's episodes (actors.episode.Summary), against a small case computed by hand."""
from __future__ import annotations

import dataclasses

import pytest

from actors.episode import EpisodeResult, Summary
from deploy import report


def runs():
    return [
        EpisodeResult(seed=0, status="goal", steps=550, time_s=10.0, last_waypoint=7, distance=1.0, control_ms=(1.0, 3.0)),
        EpisodeResult(seed=1, status="fell", steps=220, time_s=4.0, last_waypoint=2, distance=0.25, control_ms=(2.0,)),
        EpisodeResult(seed=2, status="timeout", steps=99, time_s=1.8, last_waypoint=0, distance=0.05, control_ms=(6.0,)),
        EpisodeResult(seed=3, status="goal", steps=660, time_s=12.0, last_waypoint=7, distance=1.0, control_ms=(4.0,)),
    ]


def test_the_summary_matches_the_hand_computed_case():
    s = Summary.of(runs())
    assert s.control_ms_mean == pytest.approx(16.0 / 5)  # every step of every run: 1, 3, 2, 6, 4
    assert s.control_ms_std == pytest.approx(((1 - 3.2) ** 2 + (3 - 3.2) ** 2 + (2 - 3.2) ** 2 + (6 - 3.2) ** 2
                                              + (4 - 3.2) ** 2) ** 0.5 / 5 ** 0.5)
    assert s.control_ms_p99 == pytest.approx(6.0 - 0.04 * (6.0 - 4.0))  # between the two largest of five
    assert s.avg_distance == pytest.approx((1.0 + 0.25 + 0.05 + 1.0) / 4)
    assert s.success_rate == 0.5
    assert s.time_per_waypoint_s == pytest.approx((10 / 7 + 4 / 2 + 12 / 7) / 3)  # the run at waypoint 0 is left out
    assert s.success_time_s == pytest.approx(11.0)
    assert s.last_waypoints == (7, 2, 0, 7) and s.statuses == ("goal", "fell", "timeout", "goal") and s.runs == 4


def test_no_success_gives_no_success_time_and_no_waypoint_no_time_per_waypoint():
    s = Summary.of(runs()[1:3])
    assert s.success_rate == 0 and s.success_time_s is None
    assert Summary.of(runs()[2:3]).time_per_waypoint_s is None


def test_no_episodes_is_refused_with_what_to_do():
    with pytest.raises(ValueError, match="no episodes to summarise; run at least one"):
        Summary.of([])


def test_the_json_is_the_eval_tables_column():
    assert Summary.of(runs()).to_json() == {
        "runs": 4, "control_ms": {"mean": pytest.approx(3.2), "std": pytest.approx(1.7204650534085253)},
        "avg_distance": pytest.approx(0.575), "success_rate": 0.5, "time_per_waypoint_s": pytest.approx(1.7142857142857142),
        "success_time_s": 11.0, "last_waypoints": [7, 2, 0, 7], "statuses": ["goal", "fell", "timeout", "goal"],
        "seeds": [0, 1, 2, 3]}


def test_the_dagger_runs_final_comparison_rounds_the_same_summary():
    entry = report.entry(runs())
    s = Summary.of(runs())
    assert (entry.distance, entry.success_rate, entry.control_ms, entry.control_ms_p99) == (
        round(s.avg_distance, 4), 0.5, 3.2, round(s.control_ms_p99, 4))
    assert [e.control_ms_mean for e in entry.episodes] == [2.0, 2.0, 6.0, 4.0]
    assert dataclasses.asdict(entry.episodes[1]) == {"seed": 1, "status": "fell", "steps": 220, "time_s": 4.0,
                                                     "last_waypoint": 2, "distance": 0.25, "control_ms_mean": 2.0}
