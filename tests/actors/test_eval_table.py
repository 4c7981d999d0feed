"""The evaluation report's numbers, against a small case computed by hand."""
from __future__ import annotations

import pytest

from actors.episode import EpisodeResult
from actors.eval_table import REAL_RIG, Table, report


def _runs():
    return [
        EpisodeResult(seed=0, status="goal", steps=550, time_s=10.0, last_waypoint=7, distance=1.0, control_ms=(1.0, 3.0)),
        EpisodeResult(seed=1, status="fell", steps=220, time_s=4.0, last_waypoint=2, distance=0.25, control_ms=(2.0,)),
        EpisodeResult(seed=2, status="timeout", steps=99, time_s=1.8, last_waypoint=0, distance=0.05, control_ms=(6.0,)),
        EpisodeResult(seed=3, status="goal", steps=660, time_s=12.0, last_waypoint=7, distance=1.0, control_ms=(4.0,)),
    ]


def test_report_numbers_match_the_hand_computed_case():
    r = report(_runs())
    assert r["control_ms"]["mean"] == pytest.approx(16.0 / 5)  # every step of every run: 1, 3, 2, 6, 4
    assert r["control_ms"]["std"] == pytest.approx(((1 - 3.2) ** 2 + (3 - 3.2) ** 2 + (2 - 3.2) ** 2 + (6 - 3.2) ** 2 + (4 - 3.2) ** 2) ** 0.5 / 5 ** 0.5)
    assert r["avg_distance"] == pytest.approx((1.0 + 0.25 + 0.05 + 1.0) / 4)
    assert r["success_rate"] == 0.5
    assert r["time_per_waypoint_s"] == pytest.approx((10 / 7 + 4 / 2 + 12 / 7) / 3)  # the run at waypoint 0 is left out
    assert r["success_time_s"] == pytest.approx(11.0)
    assert r["last_waypoints"] == [7, 2, 0, 7]


def test_no_success_gives_no_success_time():
    r = report(_runs()[1:3])
    assert r["success_rate"] == 0 and r["success_time_s"] is None


def test_the_markdown_table_has_a_column_per_controller_and_the_real_rig_beside_them():
    runs = _runs()
    table = Table("test", tuple(r.seed for r in runs), {"nn": report(runs), "mpc": report(runs[:2] + runs[2:])})
    md = table.markdown()
    header = next(line for line in md.splitlines() if line.startswith("| metric"))
    assert header == "| metric | nn | mpc | " + " | ".join(REAL_RIG) + " |"
    assert "| success rate | 50.0% | 50.0% | 13.3% | 20.0% |" in md
    assert "| 2 | timeout, waypoint 0 | timeout, waypoint 0 |" in md
    assert set(table.to_json()) == {"nn", "mpc"}


def test_the_mpc_plan_latency_row_shows_only_where_a_controller_has_plans():
    runs = _runs()
    mpc = {**report(runs), "plan_latency_ms": {"mean": 57.25, "std": 31.0}, "solve_over_latency": {"plans": 3, "share": 0.025}}
    table = Table("test", tuple(r.seed for r in runs), {"nn": report(runs), "mpc": mpc})
    assert ("| MPC plan latency (its solve, or the emulated latency) | n/a | 57.2 ms ± 31 (2.5% of solves here took longer) "
            "| n/a | 46 ms ± 32 |") in table.markdown()
    assert "plan_latency_ms" not in table.to_json()["nn"] and table.to_json()["mpc"]["plan_latency_ms"]["mean"] == 57.25
    assert table.to_json()["mpc"]["solve_over_latency"]["plans"] == 3
