"""Subcommands of this layer (see server/cli.py)."""

from __future__ import annotations

import argparse
import sys


def _positive_fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be > 0 and <= 1 (1 = full-length trials), got {text}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _positive_int(text: str) -> int:
    value = _non_negative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def simulate_cohort_command(args: argparse.Namespace) -> int:
    from hardware.sim.cohort import simulate_cohort

    try:
        summary = simulate_cohort(
            args.out,
            seed=args.seed,
            duration_scale=args.duration_scale,
            progress=not args.quiet,
            workers=args.workers,
        )
    except (ValueError, OSError) as exc:
        print(f"exostride simulate-cohort: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {summary['participants']} participants, {summary['trials']} trials, "
        f"{summary['samples']:,} samples, {summary['bytes'] / 1e6:.1f} MB to {summary['out_dir']} "
        f"in {summary['seconds']:.1f} s"
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add this layer's subcommands to the `exostride` parser."""
    p = sub.add_parser(
        "simulate-cohort",
        help="write the simulated Unimpaired and Post-stroke datasets (docs/simulator.md)",
        description=(
            "Simulate the paper's protocol: 6 unimpaired participants x 6 trials of 4 min (2 min at "
            "1.0 m/s, then a ramp to 1.2, 1.4, 0.8 or 0.6 m/s) and 4 post-stroke (2 left-, 2 right-paretic) "
            "participants x 6 trials of 2 min at comfortable, slow and fast speeds with the exo "
            "assisting. Deterministic given --seed. See docs/simulator.md."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="dataset folder to write (created if absent)")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--duration-scale",
        type=_positive_fraction,
        default=1.0,
        metavar="F",
        help="shorten every trial (and its speed ramp) by this factor, e.g. 0.05 for tests (default 1)",
    )
    p.add_argument("--workers", type=_positive_int, default=1, metavar="N", help="parallel processes (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=simulate_cohort_command)
