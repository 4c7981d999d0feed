"""Does Zenoh's history give a restarted subscriber every sample? A probe that uses Zenoh alone, no project code.

Four advanced publishers (cache, heartbeat, publisher detection) publish on
labels/rig-K every 20 ms; a subscriber session with an advanced subscriber (history with late-publisher detection,
recovery by heartbeat) is closed and, 1.5 s later, a new one is opened, as a restarted learner does. Does the new
subscriber get every sample each publisher's cache held (it must: the cache holds 4096)? Prints, per publisher, the
numbers the second subscriber never got below the highest it got. Run it a few times:

    python tools/probe_zenoh_history.py [PORT]

On 2026-12-24 (eclipse-zenoh 1.10.2) one run in six showed two publishers whose cached samples never came
(docs/results.md): the reason the learner asks for the batches it lacks (learner/service.py).
"""
from __future__ import annotations

import json
import sys
import threading
import time

import zenoh
from zenoh import ext

PORT = int(sys.argv[1]) if len(sys.argv) > 1 else 17462
EP = f"tcp/127.0.0.1:{PORT}"

def cfg(mode, listen=False):
    c = zenoh.Config(); c.insert_json5('mode', f'"{mode}"')
    c.insert_json5('listen/endpoints' if listen else 'connect/endpoints', f'["{EP}"]')
    c.insert_json5('scouting/multicast/enabled', 'false')
    return c

router = zenoh.open(cfg("router", listen=True))
pub_s = zenoh.open(cfg("client"))
pubs = [ext.declare_advanced_publisher(pub_s, f"labels/rig-{k}", congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.DATA_HIGH, cache=ext.CacheConfig(max_samples=4096),
        sample_miss_detection=ext.MissDetectionConfig(heartbeat=0.5, sporadic_heartbeat=None), publisher_detection=True)
        for k in range(4)]
got = {}
lock = threading.Lock()
def make_cb(tag):
    def cb(sample):
        k, n = sample.payload.to_bytes().decode().split(":")
        with lock:
            got.setdefault(tag, {}).setdefault(int(k), set()).add(int(n))
    return cb
def subscriber(tag):
    s = zenoh.open(cfg("client"))
    sub = ext.declare_advanced_subscriber(s, "labels/*", make_cb(tag),
            history=ext.HistoryConfig(detect_late_publishers=True, max_samples=4096),
            recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None))
    return s, sub
s1, sub1 = subscriber("first")
stop = threading.Event()
def publish():
    n = 0
    while not stop.is_set():
        for k, p in enumerate(pubs):
            p.put(f"{k}:{n}".encode())
        n += 1
        time.sleep(0.02)
t = threading.Thread(target=publish); t.start()
time.sleep(2.0)
sub1.undeclare(); s1.close()
time.sleep(1.5)
s2, sub2 = subscriber("second")
time.sleep(3.0)
stop.set(); t.join(); time.sleep(2.0)
out = {}
with lock:
    for k, numbers in sorted(got.get("second", {}).items()):
        hole = sorted(set(range(max(numbers) + 1)) - numbers)
        out[k] = {"got": len(numbers), "highest": max(numbers), "missing": len(hole),
                  "missing_range": [hole[0], hole[-1]] if hole else None}
print(json.dumps(out))
for s in (s2, pub_s, router):
    s.close()
