"""The ``ggpt`` command line: one sub-command per job, each registered by the room that owns it.

A room adds commands by exposing ``register(sub)`` (top-level commands) in a module listed in
``COMMAND_MODULES``, or ``register_bench(sub)`` (``ggpt bench NAME``) in ``BENCH_MODULES``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

COMMAND_MODULES = [
    "ggpt.commands.demo",
    "ggpt.commands.reconstruct",
    "ggpt.eval.cli",
    "ggpt.sfm.cli",
    "ggpt.synth.cli",
    "ggpt.train.cli",
]
BENCH_MODULES: list[str] = ["ggpt.matching.bench", "ggpt.sfm.bench", "ggpt.refine.bench", "ggpt.model.bench",
                            "ggpt.scale.bench"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ggpt", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    if BENCH_MODULES:
        bench = sub.add_parser("bench", help="benchmarks that reproduce the paper's tables (JSON + markdown)")
        bench_sub = bench.add_subparsers(dest="bench", metavar="BENCH", required=True)
        for name in BENCH_MODULES:
            importlib.import_module(name).register_bench(bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from ggpt.types import ValidationError

    try:
        return int(args.func(args) or 0)
    except (ValidationError, OSError) as exc:  # a missing, unreadable or unwritable file is the user's to fix
        what = f"{exc.filename}: {exc.strerror}" if isinstance(exc, OSError) and exc.filename and exc.strerror else exc
        print(f"ggpt {args.command}: error: {what}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        print(f"ggpt {args.command}: {str(exc) or 'interrupted'}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
