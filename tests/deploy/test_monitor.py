"""``labyrinth monitor`` shows live processes with their figures and marks a process that left as gone."""
from __future__ import annotations

import threading

from common.wire import metrics as m
from common.wire.keys import Keys
from common.wire.transport import Bus, TransportConfig, open_session, router_config
from deploy.cli import main
from deploy.commands.monitor import Board, render
from deploy.net import free_port
from tests.waiting import wait_until


def test_monitor_lists_processes_and_their_figures_and_marks_the_gone(capsys, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(router_config(endpoint))
    keys = Keys("mon")
    try:
        stay = Bus.open(TransportConfig(connect=(endpoint,)), keys, role="labeler", process="lab-1")
        leave = Bus.open(TransportConfig(connect=(endpoint,)), keys, role="actor", process="rig-0")
        stay_report = m.Reporter(stay, interval_s=0.2).__enter__()
        leave_report = m.Reporter(leave, interval_s=0.2).__enter__()
        stay_report.gauge(m.LABELS_PER_S, 88.0)
        leave_report.gauge(m.STATES_PER_S, 120.0)

        jsonl = tmp_path / "m.jsonl"

        def close_once_seen():  # rig-0 goes once the monitor has heard it, within the monitor's 2.5 s
            try:
                wait_until(lambda: jsonl.exists() and '"process": "rig-0"' in jsonl.read_text(),
                           "the monitor to hear rig-0", timeout_s=2.0)
            finally:
                leave_report.close()
                leave.close()

        closer = threading.Thread(target=close_once_seen)
        closer.start()
        code = main(["monitor", "--connect", endpoint, "--run-id", "mon", "--once", "--stale-s", "2.5", "--jsonl", str(jsonl)])
        closer.join()
        out = capsys.readouterr().out
        assert code == 0
        assert "lab-1" in out and "labels/s 88" in out and "up" in out
        assert "rig-0" in out and "gone" in out
        assert "states/s 120" in out
        assert jsonl.read_text().count('"process": "lab-1"') >= 2
    finally:
        stay_report.close()
        stay.close()
        router.close()


def test_a_silent_process_counts_as_gone():
    from common.wire.messages import Metrics

    board = Board()
    board.update("r", Metrics(role="learner", process="l", lineage="learner", time=0.0, values={m.DATASET_SIZE: 5.0}, final=False))
    assert not board.rows(stale_s=5.0)[0][-1]
    assert board.rows(stale_s=0.0)[0][-1]
    assert render(board, 5.0).row_count == 1


def test_the_pools_row_shows_busy_workers_beside_occupied_ones_and_the_learners_its_time_and_backlog():
    """Where the pool's time goes, live: workers solving, workers with a call in flight (the rest of those is each
    call's cost around its solves); and the learner's time per increment and backlog (issue 33)."""
    from rich.console import Console

    from common.wire.messages import Metrics

    board = Board()
    board.update("r", Metrics(role="labeler", process="lab", lineage="labeler", time=0.0, final=False,
                              values={m.BUSY_WORKERS: 1.74, m.OCCUPIED_WORKERS: 1.98, m.LABELS_PER_S: 51.0}))
    board.update("r", Metrics(role="learner", process="learn", lineage="learner", time=0.0, final=False,
                              values={m.TRAIN_S: 3.4, m.BACKLOG: 120.0}))
    console = Console(width=300, record=True)
    console.print(render(board, 5.0))
    text = console.export_text()
    assert "busy workers 1.7" in text and "occupied 2.0" in text and "labels/s 51" in text
    assert "train s 3.4" in text and "backlog 120" in text


def test_each_rig_of_a_fleet_gets_a_row_of_its_states_and_waits_and_a_large_fleet_one_of_their_spread():
    """Per rig: states a second and the share of the time it waits for labels (issue 33), a row each; a fleet of
    more than RIG_ROWS rigs would bury the table, so it gets one row: the slowest, the fastest, the median."""
    from rich.console import Console

    from common.wire.messages import Metrics
    from deploy.commands.monitor import RIG_ROWS

    def shown(rigs: int) -> str:
        values = {m.RIGS: float(rigs), m.STATES_PER_S: 9.0}
        for k in range(rigs):
            values[m.rig_metric(f"rig-{k}", "states_per_s")] = 5.0 + k
            values[m.rig_metric(f"rig-{k}", "wait_fraction")] = 0.9 - 0.01 * k
        board = Board()
        board.update("r", Metrics(role="actor", process="rig", lineage="rig", time=0.0, final=False, values=values))
        console = Console(width=300, record=True)
        console.print(render(board, 5.0))
        return console.export_text()

    few = shown(2)
    assert "rig-0" in few and "states/s 5.0, waiting 90%" in few and "states/s 6.0, waiting 89%" in few
    many = shown(RIG_ROWS + 2)
    assert "rig-0 " not in many and f"{RIG_ROWS + 2} rigs" in many
    assert "states/s 5.0-14.0 (median 10.0), waiting 81%-90%" in many
