"""``tmskills``: the command line. Each sub-command lives in its own module.

A command module exposes ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. The error boundary is here: bad input raises
:class:`tmskills.errors.UserError`, and a file that cannot be read or written raises an
``OSError`` naming it; both are printed as one line with exit status 2. Anything else is a
bug and keeps its traceback. ``--debug`` (or ``TMSKILLS_DEBUG=1``) shows the traceback of
user errors too.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from tmskills.errors import UserError

COMMANDS = {  # in the order of the pipeline
    "rollout": "tmskills.commands.rollout",
    "plan": "tmskills.commands.plan",
    "collect": "tmskills.commands.collect",
    "train": "tmskills.commands.train",
    "finetune": "tmskills.commands.finetune",
    "evaluate": "tmskills.commands.evaluate",
    "heatmap": "tmskills.commands.heatmap",
    "wipe-area": "tmskills.commands.wipe_area",
    "calibrate": "tmskills.commands.calibrate",
    "safety": "tmskills.commands.safety",
    "demo": "tmskills.commands.demo",
    "franka": "tmskills.commands.franka",
    "reproduce": "tmskills.commands.reproduce",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tmskills", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--debug", action="store_true", help="show the full traceback of every error (also TMSKILLS_DEBUG=1)"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = args.debug or os.environ.get("TMSKILLS_DEBUG", "") not in ("", "0")
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("tmskills: interrupted", file=sys.stderr)
        return 130
    except (UserError, OSError) as exc:
        if debug or (isinstance(exc, OSError) and exc.filename is None):
            raise  # an OSError without a file is not the user's input: keep its traceback
        print(f"tmskills {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
