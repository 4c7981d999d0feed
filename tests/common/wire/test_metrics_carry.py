"""A role's counters span its restarts: the reporter keeps them where the next process of its lineage finds them
(issue 32: after a kill and a restart, the summary's rejected left out what the killed process had counted)."""
from __future__ import annotations

from common.wire import metrics as m
from common.wire.keys import Keys
from common.wire.loopback import Loopback
from common.wire.messages import Metrics
from common import wire
from tests.waiting import wait_until


def test_a_restarted_process_goes_on_from_the_counters_its_predecessor_kept(tmp_path):
    keys = Keys("carry")
    kept = tmp_path / "counters" / "labeler.json"
    net = Loopback()
    with net.bus(keys, role="labeler", process="lab-1") as bus:
        report = m.Reporter(bus, interval_s=3600, lineage="labeler", carry=kept)
        report.count(m.LABELLED, 40)
        bus.subscribe(keys.control, wire.Decoder(), lambda _: None)
        bus.publisher(keys.control).put(b"\xc1 garbage")  # one rejection, counted by the bus's decoder
        wait_until(lambda: bus.rejected == 1, "the rejection")
        report.publish()  # what it keeps with every report; then it is killed: no final report
    heard: list[Metrics] = []
    with net.bus(keys, role="labeler", process="lab-2") as bus, net.bus(keys, role="dagger", process="d") as dagger:
        dagger.subscribe(keys.all_metrics, wire.Decoder(Metrics), heard.append)
        report = m.Reporter(bus, interval_s=3600, lineage="labeler", carry=kept)
        assert report.carried == {m.LABELLED: 40.0, m.REJECTED: 1.0}
        report.count(m.LABELLED, 2)
        totals = report.close()
        wait_until(lambda: heard, "the final report")
    assert totals[m.LABELLED] == 42 and totals[m.REJECTED] == 1
    assert heard[0].lineage == "labeler" and heard[0].process == "lab-2"


def test_an_unreadable_counters_file_counts_from_zero(tmp_path):
    kept = tmp_path / "learner.json"
    kept.write_text("{torn")
    with Loopback().bus(Keys("carry2"), role="learner", process="l") as bus:
        assert m.Reporter(bus, interval_s=3600, carry=kept).counters == {}
