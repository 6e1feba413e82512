"""`exostride bench streaming|training|loop|timing|abuse`: each benchmark prints one JSON object (docs/benchmarks.md)."""

from __future__ import annotations

import argparse
import importlib

BENCHMARKS = ("streaming", "training", "loop", "timing", "abuse")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark of docs/benchmarks.md and print JSON")
    p.add_argument("name", choices=BENCHMARKS)
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options of that benchmark (see --help)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    module = importlib.import_module(f"bench.{args.name}")
    return int(module.main(args.rest) or 0)
