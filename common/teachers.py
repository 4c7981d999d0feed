"""Who gave a label: the teacher's name that every dataset row carries (``Samples.teacher``).

A label is a function of the state, the episode's history and the expert: its
settings (``labeler.config.ExpertConfig``), the model it plans with
(:class:`common.dynamics.PlateModel`) and the control period its stages last.
Two experts that differ in any of these are two teachers, and a network
trained on their labels learns from both; so each row names its teacher as
``KIND@DIGEST`` (or a bare kind where there are no settings):

- ``mpc@3fa2c1d09b``: the MPC expert; the digest is the first
  :data:`DIGEST_CHARS` hex digits of the SHA-256 of its settings, model and
  period as canonical JSON (the board is not in it: the same expert on two
  boards is one teacher, and the board is the dataset's).
- ``mpc-privileged@...``: the expert told each episode's true rig (simulation
  only, ``labeler.privileged``); its digest covers the settings and the
  nominal model it is built from, since the true one changes every episode.
- ``stand-in``: the pipeline benchmarks' stand-in (``labeler.standin``),
  whose labels are no expert's.
- ``controller:NAME``: a controller used as a labeller (``labyrinth collect``).

``labyrinth data info`` counts the rows per teacher.
"""
from __future__ import annotations

import hashlib
import json

MPC = "mpc"
PRIVILEGED = "mpc-privileged"
STAND_IN = "stand-in"
UNKNOWN = "unknown"
"""The teacher of rows written before datasets named it (dataset schema versions 1 and 2)."""
KINDS = (MPC, PRIVILEGED)
"""The kinds of expert whose name carries a digest of their settings."""
DIGEST_CHARS = 10


def digest(settings: dict) -> str:
    """The first :data:`DIGEST_CHARS` hex digits of the SHA-256 of ``settings`` (JSON-able) as canonical JSON."""
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:DIGEST_CHARS]


def name(kind: str, settings: dict) -> str:
    """``KIND@DIGEST``: the teacher an expert of this kind and these settings is."""
    if kind not in KINDS:
        raise ValueError(f"teacher: unknown expert kind {kind!r}; use one of {KINDS}")
    return f"{kind}@{digest(settings)}"


def controller(controller_name: str) -> str:
    """The teacher a controller used as a labeller is."""
    return f"controller:{controller_name}"
