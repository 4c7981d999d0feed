"""A local Ray started by the project runs its workers at normal priority (Ray's default nices them to 15), and
without task events (kept in its GCS for a dashboard a local Ray does not run, they grew it steadily)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

PROBE = """
import os, ray
from deploy.ray_pool import init_ray
init_ray(address=None, num_cpus=1)
@ray.remote(num_cpus=1)
class Probe:
    def nice(self):
        return os.nice(0)
    def task_events(self):
        return os.environ.get("RAY_task_events_report_interval_ms")
probe = Probe.remote()
print("niceness", ray.get(probe.nice.remote()))
print("task events every", ray.get(probe.task_events.remote()))
ray.shutdown()
"""


@pytest.mark.slow
def test_local_ray_workers_are_not_niced():
    # a separate interpreter: the tests' shared Ray session was started by plain ray.init
    env = {k: v for k, v in os.environ.items()
           if k not in ("RAY_worker_niceness", "RAY_ADDRESS", "RAY_task_events_report_interval_ms")}
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "niceness 0" in done.stdout
    assert "task events every 0" in done.stdout
