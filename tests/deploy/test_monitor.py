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
