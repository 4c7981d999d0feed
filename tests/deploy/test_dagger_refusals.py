"""A second run of one id is refused before it starts anything (issue 32: a second `labyrinth dagger --connect`
with the same run id reused the first run's names, stored its labels and stopped its roles): the run id live on
the router, or the run directory held by a running dagger, is refused in one line."""
from __future__ import annotations

import pytest

from common.wire.keys import Keys
from common.wire.transport import TransportConfig, open_session
from deploy.online_run import DaggerOptions, OnlineRun
from deploy.errors import UsageError


def test_a_run_id_live_on_the_router_is_refused_before_any_role_starts(router, tmp_path):
    keys = Keys("twin")
    first = open_session(TransportConfig(connect=(router,)))
    token = first.liveliness().declare_token(keys.alive("actor", "rig-0"))  # the first run's rig
    try:
        run = OnlineRun(DaggerOptions(run_id=keys.run, connect=(router,), run_dir=tmp_path / "second"))
        with pytest.raises(UsageError, match=r"run twin is already live on .*\(actor/rig-0\); give this run another "
                                             r"--run-id"):
            run.execute()
        assert run.launcher.children == []  # nothing was started
    finally:
        token.undeclare()
        first.close()


def test_a_run_directory_held_by_a_running_dagger_is_refused(tmp_path):
    first = OnlineRun(DaggerOptions(run_id="held", run_dir=tmp_path))
    try:
        with pytest.raises(UsageError, match="is held by another labyrinth dagger that is running"):
            OnlineRun(DaggerOptions(run_id="held", run_dir=tmp_path))
    finally:
        first._lock_file.close()
        first._jsonl.close()
    OnlineRun(DaggerOptions(run_id="held", run_dir=tmp_path))._lock_file.close()  # free again once the first ends
