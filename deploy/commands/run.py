"""``labyrinth run``: the main job — online DAgger on the simulated ``brio`` rig, all on this machine.

The same as ``labyrinth dagger`` with its defaults: an embedded Zenoh router
on loopback, a local Ray pool of MPC labellers (cores minus one), the
learner, the rig actor and the evaluator, from a random network until the
network's held-out episodes reach the expert's distance (all at the goal) or
the time budget runs out; then the network against the expert on the same
seeds. Every ``labyrinth dagger`` flag applies.
"""
from __future__ import annotations

import argparse

from deploy.commands import dagger


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="the main job: online DAgger on the simulated brio rig", description=__doc__)
    dagger.add_dagger_options(p)
    p.set_defaults(handler=dagger.handle)
