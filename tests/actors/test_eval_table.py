"""The evaluation report's table: a column per controller (its episodes' Summary), the real rig beside them."""
from __future__ import annotations

from actors.episode import Summary
from actors.eval_table import REAL_RIG, Table
from tests.actors.test_episode import runs as _runs


def report(runs):
    return Summary.of(runs).to_json()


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


def test_without_its_runs_the_report_is_the_table_alone():
    """What eval and dagger print: the metrics, beside the real rig, without the seed-by-seed section."""
    runs = _runs()
    table = Table("test", tuple(r.seed for r in runs), {"nn": report(runs)})
    head = table.markdown(runs=False)
    assert "| success rate | 50.0% | 13.3% | 20.0% |" in head and "## Runs" not in head
    assert table.markdown().startswith(head) and "## Runs" in table.markdown()[len(head):]
