"""``tmskills``: the command line. Each sub-command lives in its own module.

A command module exposes ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Bad input raises :class:`tmskills.errors.UserError` (or
``ValueError``/``OSError``), which is printed as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {  # in the order of the pipeline
    "rollout": "tmskills.commands.rollout",
    "plan": "tmskills.commands.plan",
    "collect": "tmskills.commands.collect",
    "train": "tmskills.commands.train",
    "evaluate": "tmskills.commands.evaluate",
    "heatmap": "tmskills.commands.heatmap",
    "safety": "tmskills.commands.safety",
    "demo": "tmskills.commands.demo",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tmskills", description=__doc__.splitlines()[0])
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
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("tmskills: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"tmskills {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
