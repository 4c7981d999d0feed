"""The one ending of an online run, for ``labyrinth dagger`` and ``labyrinth drill`` alike.

::

    summary = OnlineRun(o).execute()           # the roles stopped, the totals reconciled
    ending = run_end.finish(o, summary)        # the files below written
    return ending.exit_code

:func:`finish`, in order:

* copies the newest weights (RUN_DIR/weights/vN.safetensors) to RUN_DIR/final.safetensors;
* runs the final comparison, the final network against the expert on ``o.final_episodes`` held-out
  seeds (:mod:`deploy.report`), into RUN_DIR/comparison.md, when that is above 0 and the run neither failed
  nor was interrupted (an interrupted run is not held up for minutes: ``labyrinth eval`` can compare later);
* draws the curve, RUN_DIR/dagger_curve.png, when a version was evaluated;
* writes RUN_DIR/summary.json, the :class:`deploy.run_summary.RunSummary` with all of the above in it (a drill's
  faults included).

Its :class:`Ending` says how the command exits (:attr:`Ending.exit_code`): 1 when a role failed, or a drill did
not recover from every fault without losing a batch; 130 when a signal ended the run early; 0 otherwise.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from deploy.run_summary import RunSummary, to_json
from learner.resume import latest_weights

if TYPE_CHECKING:
    from actors.eval_table import Table
    from deploy.online_run import DaggerOptions

OK, FAILED, INTERRUPTED = 0, 1, 130
"""The exit codes of a finished run."""


@dataclass(frozen=True)
class Ending:
    """A run, finished: its summary (as summary.json holds it) and the final comparison's table, if one ran."""

    summary: RunSummary
    """What the run came to, the final model and comparison included."""
    table: Table | None
    """The final comparison in ``labyrinth eval``'s table (None: none ran)."""

    @property
    def exit_code(self) -> int:
        """1 when a role failed or a drill did not recover every fault without loss, 130 when interrupted, else 0."""
        s = self.summary
        if s.failure:
            return FAILED
        if s.interrupted:
            return INTERRUPTED
        if s.drill is not None and not (s.all_recovered and s.delivery.get("batches_lost") == 0):
            return FAILED
        return OK


def finish(o: DaggerOptions, summary: RunSummary) -> Ending:
    """End the run ``o`` whose roles came to ``summary``: the final model, the comparison when asked for, the
    curve, summary.json (see the module's docstring)."""
    run_dir = Path(o.run_dir)
    final_model = copy_final_model(run_dir)
    summary = dataclasses.replace(summary, final_model=None if final_model is None else str(final_model))
    table = None
    if o.final_episodes and not summary.failure and not summary.interrupted:
        summary, table = _compare(o, summary, final_model)
    if summary.evals:
        from deploy import report

        report.plot_curve(summary.evals, summary.expert_distance, run_dir / "dagger_curve.png",
                          title=f"DAgger on {o.layout}: run {o.run_id}")
    (run_dir / "summary.json").write_text(to_json(summary, indent=1))
    return Ending(summary, table)


def copy_final_model(run_dir: Path) -> Path | None:
    """RUN_DIR/final.safetensors, a copy of the newest version's weights (None: the run published none)."""
    newest = latest_weights(run_dir)
    if newest is None:
        return None
    final = run_dir / "final.safetensors"
    shutil.copyfile(newest, final)
    return final


def _compare(o: DaggerOptions, summary: RunSummary, final_model: Path | None) -> tuple[RunSummary, Table]:
    """The final comparison on the held-out seeds, written to comparison.md and into the summary."""
    from actors.held_out import eval_seeds
    from deploy import report
    from deploy.controllers import ControllerOptions

    seeds = eval_seeds(o.final_episodes)
    controllers = {"network": ControllerOptions(name="nn", model=str(final_model))} if final_model is not None else {}
    controllers["expert"] = ControllerOptions(name="mpc", mpc_expert=o.expert)
    print(f"dagger: final comparison on {len(seeds)} held-out seeds ...", file=sys.stderr, flush=True)
    episodes = report.compare(controllers, layout=o.layout, rig=o.rig, seeds=seeds,
                              workers=min(2, os.cpu_count() or 1))
    comparison = report.comparison(episodes)
    table = report.table(episodes, o.layout, seeds)
    path = Path(o.run_dir) / "comparison.md"
    path.write_text(table.markdown())
    return dataclasses.replace(summary, comparison=comparison, comparison_table=str(path),
                               final=None if comparison.network is None else comparison.network.score,
                               expert=comparison.expert.score), table
