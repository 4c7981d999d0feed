"""The evaluation report: the method's table 3.1 for any set of controllers, on the same seeds.

Each controller's column is :meth:`actors.episode.Summary.to_json` of its episodes (control
time, distance, success rate, time per waypoint, success time, every run's last waypoint), with the
MPC's plan latency where it has plans.

:data:`REAL_RIG` holds the method's own figures on the real rig, shown beside them.
"""
from __future__ import annotations

from dataclasses import dataclass

REAL_RIG = {
    "real rig: network (MoE)": {"control_ms": {"mean": 1.0, "std": 0.1}, "avg_distance": 0.644, "success_rate": 0.133,
                                "time_per_waypoint_s": 0.76, "success_time_s": 59.0},
    "real rig: NMPC": {"control_ms": {"mean": 46.0, "std": 32.0}, "avg_distance": 0.615, "success_rate": 0.20,
                       "time_per_waypoint_s": 0.71, "success_time_s": 57.8,
                       "plan_latency_ms": {"mean": 46.0, "std": 32.0}},
}
"""The method's table 3.1: 15 runs each on the real BRIO rig (reference, not measured here)."""


def _over(r: dict) -> str:
    """How many emulated plans took longer to solve here than their drawn latency (counted, not waited for)."""
    over = r.get("solve_over_latency")
    return f" ({over['share']:.1%} of solves here took longer)" if over else ""


ROWS = (
    ("control input time", lambda r: f"{r['control_ms']['mean']:.3g} ms ± {r['control_ms']['std']:.2g}"),
    ("average distance along the path", lambda r: f"{r['avg_distance']:.1%}"),
    ("success rate", lambda r: f"{r['success_rate']:.1%}"),
    ("time per waypoint", lambda r: "n/a" if r["time_per_waypoint_s"] is None else f"{r['time_per_waypoint_s']:.2f} s"),
    ("time of a successful run", lambda r: "n/a" if r["success_time_s"] is None else f"{r['success_time_s']:.1f} s"),
    ("MPC plan latency (its solve, or the emulated latency)",
     lambda r: f"{r['plan_latency_ms']['mean']:.3g} ms ± {r['plan_latency_ms']['std']:.2g}" + _over(r) if r.get("plan_latency_ms") else "n/a"),
)
"""The table's rows. The real rig's NMPC column gives its solve time as control time; here the MPC's
control time is the wall time of a control step (plans are solved once per plan, the tracker every step),
and the time a plan takes to take effect is the last row."""


@dataclass(frozen=True)
class Table:
    """The report of several controllers on one board and the same seeds."""

    board: str
    seeds: tuple[int, ...]
    reports: dict
    """Controller name -> its column (:meth:`actors.episode.Summary.to_json`, plus ``plan_latency_ms``, and the experts
    the privileged MPC built, ``privileged``)."""

    def markdown(self, *, reference: dict | None = REAL_RIG, runs: bool = True) -> str:
        """The report; ``runs=False`` leaves out its last section, every run seed by seed (what a terminal shows)."""
        columns = dict(self.reports)
        if reference:
            columns.update(reference)
        names = list(columns)
        lines = [f"# Evaluation on `{self.board}`", "",
                 f"{len(self.seeds)} runs per controller, seeds {self.seeds[0]} to {self.seeds[-1]}, the same for every "
                 "controller; control time is wall time per control step on one core.", "",
                 "| metric | " + " | ".join(names) + " |", "| --- |" + " --- |" * len(names)]
        for label, fmt in ROWS:
            lines.append(f"| {label} | " + " | ".join(fmt(columns[n]) for n in names) + " |")
        lines += ["", "Columns starting with \"real rig\" are the method's own figures on the real rig (table 3.1), "
                  "for reference."]
        if not runs:
            return "\n".join(lines) + "\n"
        lines += ["", "## Runs", "",
                  "| seed | " + " | ".join(self.reports) + " |", "| --- |" + " --- |" * len(self.reports)]
        for i, seed in enumerate(self.seeds):
            cells = []
            for r in self.reports.values():
                cells.append(f"{r['statuses'][i]}, waypoint {r['last_waypoints'][i]}")
            lines.append(f"| {seed} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict:
        keep = ("control_ms", "avg_distance", "success_rate", "time_per_waypoint_s", "success_time_s", "last_waypoints",
                "statuses", "seeds", "runs")
        return {name: {k: r[k] for k in (*keep, "plan_latency_ms", "solve_over_latency", "privileged") if k in r} for name, r in self.reports.items()}
