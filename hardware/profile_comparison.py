"""Stance-aware vs proportional assistance on the simulated participant: peak torque in stance and in swing.

Each profile runs the same simulated participant (same seed) through the real loop (walker, streaming
model, torque commander, simulated MCU on the virtual bus) on the simulated clock. Stance and swing
are the walker's ground truth, so a wrong stance prediction by the model shows up as torque in the
wrong phase. Peaks are of the torque the simulated MCU measures (delivered) and of the command,
after the gain ramp has reached its target.

    python -m hardware.profile_comparison --duration-s 40 --seed 4   # prints JSON (docs/safety.md)
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from hardware.assistance_profile import PROFILES, STANCE_AWARE
from hardware.channel import LoopConfig, Rearm, SourceName, Start
from hardware.loop import PERIOD_S, TickRecord
from hardware.rig import build_rig, validate_config
from hardware.sources.simulated import SimulatedSource, simulated_profile
from hardware.torque_command import GAIN_RAMP_PER_S

SETTLE_S: float = 1.0  # after the ramp reaches its target
LATE_SWING_S: float = 0.1


def phase_peaks(records: list[TickRecord]) -> dict[str, float]:
    """Plantarflexion (positive) and dorsiflexion (negative, as a magnitude) torque peaks in stance and
    swing, the plantarflexion peak of late swing (from :data:`LATE_SWING_S` after toe-off, past the
    fade and the filter's tail), and the plantarflexion impulse in swing per stride."""
    stance = np.array([r.stance for r in records]) >= 0.5
    since_toe_off = np.zeros(len(stance))
    for i in range(1, len(stance)):
        since_toe_off[i] = 0.0 if stance[i] else since_toe_off[i - 1] + PERIOD_S
    late = ~stance & (since_toe_off >= LATE_SWING_S)
    n_strides = max(int(np.count_nonzero(stance[1:] & ~stance[:-1])), 1)
    out: dict[str, float] = {"strides": n_strides}
    for name, values in (("measured", [r.measured_nm for r in records]), ("command", [r.command_nm for r in records])):
        torque = np.nan_to_num(np.asarray(values, dtype=np.float64))
        for phase, mask in (("stance", stance), ("swing", ~stance), ("late_swing", late)):
            part = torque[mask] if mask.any() else np.zeros(1)
            out[f"{name}_pf_peak_{phase}_nm"] = round(float(max(part.max(), 0.0)), 3)
            if phase != "late_swing":
                out[f"{name}_df_peak_{phase}_nm"] = round(float(max(-part.min(), 0.0)), 3)
        impulse = float(np.clip(torque[~stance], 0.0, None).sum() * PERIOD_S) / n_strides
        out[f"{name}_pf_impulse_swing_nm_s_per_stride"] = round(impulse, 4)
    return out


def run_profile(
    profile: str, duration_s: float, seed: int, gain_fraction: float, swing_df_floor_nm: float | None, model_path: str
) -> dict[str, object]:
    walker = simulated_profile({"seed": seed})  # the participant record of the walker simulated
    config = LoopConfig(
        session_id=0, body_mass_kg=walker.body_mass_kg, height_m=walker.height_m, gain_fraction=gain_fraction,
        max_torque_nm=35.0, model_path=model_path, source=SourceName.SIMULATED, source_options={"seed": seed},
        realtime=False, assistance_profile=profile,
        swing_df_floor_nm=swing_df_floor_nm if profile == STANCE_AWARE else None,
    )  # fmt: skip
    validate_config(config)
    rig = build_rig(config, realtime=False)
    try:
        loop = rig.loop
        if not isinstance(loop.source, SimulatedSource):
            raise TypeError(f"a simulated source was configured, {type(loop.source).__name__} was built")
        loop.handle(Start())
        loop.handle(Rearm())
        settle_ticks = round((gain_fraction / GAIN_RAMP_PER_S + SETTLE_S) * 100)
        loop.run_simulated(settle_ticks)
        records = loop.run_simulated(round(duration_s * 100))
        if loop.safety.history:
            raise RuntimeError(f"the {profile} run faulted: {loop.safety.history}")
    finally:
        rig.close()
    return {"profile": profile, "swing_df_floor_nm": config.swing_df_floor_nm, **phase_peaks(records)}


def compare_profiles(
    duration_s: float = 20.0,
    seed: int = 4,
    gain_fraction: float = 0.3,
    swing_df_floor_nm: float | None = None,
    model_path: str = "",
) -> dict[str, object]:
    """Both profiles on the same participant; ``duration_s`` of assisted walking each."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
    return {
        "duration_s": duration_s, "seed": seed, "gain_fraction": gain_fraction, "model": model_path or "shipped default",
        "profiles": [run_profile(p, duration_s, seed, gain_fraction, swing_df_floor_nm, model_path) for p in PROFILES],
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--gain", type=float, default=0.3)
    parser.add_argument("--swing-df-floor-nm", type=float, default=None)
    parser.add_argument("--model", default="", help="model artifact (default: the shipped model)")
    args = parser.parse_args(argv)
    print(
        json.dumps(
            compare_profiles(args.duration_s, args.seed, args.gain, args.swing_df_floor_nm, args.model), indent=2
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
