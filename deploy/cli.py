"""The ``labyrinth`` command: one entry point, one module per subcommand."""
from __future__ import annotations

import argparse
import logging
import sys

from common.config import ConfigError
from common.files.dataset import DatasetError
from common.layout import LayoutError
from common.files.modelfile import ModelFileError
from common.files.recording import RecordingError
from common.files.statefile import StateFileError
from actors.native_policy import Unavailable
from actors.ros.config import RigError
from common.wire.transport import TransportError
from labeler.kernels import KernelError
from deploy.commands import (actor, augment, bench, certs, collect, dagger, data, drill, eval, fake_rig, kernels, label,
                             labeler, layout, learner, moe, monitor, record, replay, router, run, show, sim, train)
from deploy.errors import UsageError
from deploy.stopping import Terminated, unwinding

SUBCOMMANDS = (run, dagger, router, certs, actor, labeler, learner, monitor, sim, eval, layout, show, collect, augment,
               label, data, train, moe, bench, fake_rig, record, replay, drill, kernels)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="labyrinth",
        description="Teach a network to steer a ball through a BRIO labyrinth by imitating an MPC expert.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handed = getattr(args, "settings", None)  # a launcher's settings file carries its child's log level too
    verbose = max(args.verbose, getattr(handed, "verbose", 0))
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(verbose, 2)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        with unwinding():  # SIGTERM and SIGHUP unwind the command as Ctrl-C does: a rig it drives gets zero velocity
            return int(args.handler(args) or 0)
    except Terminated as exc:
        print(f"labyrinth {args.command}: stopped by {exc.name}", file=sys.stderr)
        return 128 + exc.signum
    except (LayoutError, ConfigError, UsageError, ModelFileError, DatasetError, RecordingError, StateFileError,
            TransportError, RigError, Unavailable, KernelError) as exc:
        print(f"labyrinth {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"labyrinth {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
