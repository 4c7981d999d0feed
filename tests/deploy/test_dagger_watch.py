"""What ``labyrinth dagger`` records of each published version comes from the Weights message, never from
parsing its model file; a payload on the weights key that is no valid Weights message is counted, not recorded."""
from __future__ import annotations

import json

from common import wire
from common.keys import Keys
from common.loopback import Loopback
from common.messages import Weights
from deploy.dagger import DaggerOptions, DaggerRun
from tests.waiting import wait_until
from tests.common.wire_samples import body, envelope


def test_a_versions_row_holds_the_figures_its_weights_message_carries(tmp_path):
    keys = Keys("watch")
    run = DaggerRun(DaggerOptions(run_dir=tmp_path, run_id=keys.run))
    weights = Weights(version=2, sha256="0" * 64, model=b"not a model file", board="brio", samples=2000,
                      time=run.watch.started + 5.0, train_s=3.456, loss=0.0125)
    net = Loopback()
    with net.bus(keys, role="dagger", process="dagger") as bus, net.bus(keys, role="learner", process="l") as learner:
        bus.subscribe(keys.weights, wire.Decoder(Weights, where="dagger weights"), run._on_weights)  # as execute()
        publisher = learner.publisher(keys.weights)
        publisher.put(b"\xc1 garbage")
        publisher.put(envelope("weights", body("weights"), v=1))  # a learner of the previous schema
        learner.put(publisher, weights)
        wait_until(lambda: run.watch.weights, "the row of v2")
        rejected = bus.rejected
    run._jsonl.close()
    row = {"version": 2, "samples": 2000, "wall_s": 5.0, "train_s": 3.46, "loss": 0.0125}
    assert run.watch.weights == [row]
    assert rejected == 2
    assert [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()] == [
        dict(row, type="weights")]
