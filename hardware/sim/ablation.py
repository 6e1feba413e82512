"""Sensor-error ablation: simulate with groups of IMU/encoder errors switched off (docs/simulator.md).

Each group zeroes the magnitudes of one kind of error in :mod:`hardware.sim.sensors` while it is
active. The random draws are still made (with zero spread), so a cohort simulated without a group
holds the same walkers, strides and moments as the full one and differs only in that error: a
model trained on each tells what the error costs.

``python -m hardware.sim.ablation --without soft_tissue,bias --out DIR [--seed N] [--duration-scale F]``
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from hardware.sim import sensors
from hardware.sim.cohort import simulate_cohort

# The sensors module's constants each group sets to zero.
ERROR_GROUPS: dict[str, tuple[str, ...]] = {
    "misalignment": ("MISALIGNMENT_LIMIT_DEG",),
    "orientation": ("ORIENTATION_ERROR_SD_DEG", "ORIENTATION_DRIFT_SD_DEG"),
    "soft_tissue": ("WOBBLE_PEAK_RANGE_DEG",),
    "bias": ("GYRO_BIAS_SD_DPS", "GYRO_BIAS_DRIFT_SD_DPS", "ACC_BIAS_SD_MPS2", "ENCODER_OFFSET_SD_DEG"),
    "noise": ("ORIENTATION_NOISE_SD_DEG", "GYRO_NOISE_SD_DPS", "ACC_NOISE_SD_MPS2", "ENCODER_NOISE_SD_DEG"),
}


def parse_groups(spec: str) -> list[str]:
    """``all`` or a comma list of :data:`ERROR_GROUPS` names."""
    names = list(ERROR_GROUPS) if spec.strip() == "all" else [n.strip() for n in spec.split(",") if n.strip()]
    unknown = [n for n in names if n not in ERROR_GROUPS]
    if unknown or not names:
        raise ValueError(f"error groups are all or a comma list of {', '.join(ERROR_GROUPS)}; got {spec!r}")
    return names


def _zero_like(value: object) -> object:
    return 0.0 if isinstance(value, float) else np.zeros_like(np.asarray(value, dtype=np.float64))


@contextmanager
def without(*groups: str) -> Iterator[None]:
    """While active, the sensors draw the errors of ``groups`` with zero magnitude (restored afterwards)."""
    names = [name for group in parse_groups(",".join(groups)) for name in ERROR_GROUPS[group]]
    saved = {name: getattr(sensors, name) for name in names}
    try:
        for name, value in saved.items():
            setattr(sensors, name, _zero_like(value))
        yield
    finally:
        for name, value in saved.items():
            setattr(sensors, name, value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hardware.sim.ablation", description=__doc__.splitlines()[0])
    parser.add_argument("--without", required=True, help=f"all, or a comma list of {', '.join(ERROR_GROUPS)}")
    parser.add_argument("--out", required=True, help="dataset folder to write")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration-scale", type=float, default=1.0)
    args = parser.parse_args(argv)
    try:
        groups = parse_groups(args.without)
    except ValueError as exc:
        parser.error(str(exc))
    with without(*groups):
        # One worker: the switched-off magnitudes live in this process.
        summary = simulate_cohort(args.out, seed=args.seed, duration_scale=args.duration_scale, workers=1)
    print(json.dumps({**summary, "without": groups}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
