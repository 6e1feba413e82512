"""`exostride bench timing`: peak timing of the torque as delivered, on the simulated demo participant.

The demo participant (the simulated source's default: post-stroke, seed 0, comfortable speed, exo
assisting as in the simulated post-stroke trials) walks for ``--seconds``. Each model runs over
the stream with the numpy streaming engine; its estimate goes through the loop's assist filter
(:func:`estimator.runtime.delivery.delivered_estimate`, 2nd-order 7 Hz Butterworth). DF and PF peak
timing and magnitude errors (docs/data-format.md, peak report) are given for the raw and the
delivered estimate against the moment at the same instant (the model's target kind, no lead).
The paper's prototype: 1.94 ± 0.97 % GC (DF) and 1.56 ± 0.95 % GC (PF).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="exostride bench timing", description=__doc__.splitlines()[0])
    p.add_argument(
        "--models", nargs="+", type=Path, default=None, help="model artifacts (default: the shipped default model)"
    )
    p.add_argument("--seconds", type=float, default=60.0, help="walking time of the demo participant (default 60)")
    p.add_argument("--seed", type=int, default=0, help="the demo participant's seed (default 0, as in the demo)")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    args = p.parse_args(list(argv))
    if not 10.0 <= args.seconds <= 3600.0:
        p.error(f"--seconds must be in [10, 3600], got {args.seconds}")
    return args


def demo_walk(seconds: float, seed: int = 0) -> tuple[Any, Any]:
    """(trial frame, Participant) of the simulated demo participant walking with the exo."""
    from hardware.sim.assistance import PhaseBasedAssist
    from hardware.sim.cohort import participant_record
    from hardware.sim.participant import sample_profile
    from hardware.sim.speed_schedule import constant_speed
    from hardware.sim.walker import SimulatedWalker

    profile = sample_profile("post_stroke", "SIM01", np.random.default_rng(seed))
    speed = profile.comfortable_speed_mps
    walker = SimulatedWalker(profile, constant_speed(speed), seed=seed, exo_active=True)
    assist = PhaseBasedAssist(profile.body_mass_kg, speed, profile.leg_length_m, rng=np.random.default_rng(seed + 1))
    return walker.run(seconds, assist=assist), participant_record(profile)


def _summary(block: dict[str, Any]) -> dict[str, Any]:
    return {
        name: block["peaks"][name]
        for name in ("df_timing_error", "pf_timing_error", "df_magnitude_error", "pf_magnitude_error")
    }


def time_model(path: Path, prepared: Any, height_m: float) -> dict[str, Any]:
    """Raw and delivered peak errors of one model on the prepared demo walk (of a walker ``height_m`` tall)."""
    from estimator.data.loaded_trials import targets_of
    from estimator.evaluation.evaluate import model_target
    from estimator.evaluation.report import peak_error_report
    from estimator.runtime.artifact import load_artifact
    from estimator.runtime.delivery import delivered_estimate
    from estimator.runtime.streaming import StreamingEstimator

    artifact = load_artifact(path)
    input_set = artifact.input_set
    target, lead = model_target(artifact)
    engine = StreamingEstimator(artifact, height_m=height_m)
    estimate, _ = engine.run(prepared.x_model if input_set == "model" else prepared.x_imu27)
    truth, stance, valid = targets_of(prepared, target, 0)
    valid = valid & (np.arange(len(truth)) >= engine.receptive_field - 1)
    report = peak_error_report(
        prepared.time_s, truth, estimate, stance, valid=valid, delivered=delivered_estimate(estimate)
    )
    return {
        "model": str(path),
        "model_id": artifact.model_id,
        "target": target,
        "lead_ms": lead * 10.0,
        "n_strides": report["n_strides"],
        "r2_raw": report["metrics"]["r2"],
        "r2_delivered": report["delivered"]["metrics"]["r2"],
        "raw": _summary(report),
        "delivered": _summary(report["delivered"]),
    }


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse(argv or [])
    from estimator.data.preprocess import prepare_trial
    from estimator.runtime.artifact import default_model_path

    frame, participant = demo_walk(args.seconds, args.seed)
    prepared = prepare_trial(frame, participant, "demo")
    models = args.models or [default_model_path()]
    result = {
        "participant": participant.participant_id,
        "seconds": args.seconds,
        "seed": args.seed,
        "paper_timing_error_pct_gc": {"df": 1.94, "pf": 1.56},
        "models": [time_model(m, prepared, participant.height_m) for m in models],
    }
    if not args.json:
        for m in result["models"]:
            d = m["delivered"]
            print(
                f"{m['model_id']} (lead {m['lead_ms']:.0f} ms): delivered DF timing {d['df_timing_error']['mean']:.2f} "
                f"PF timing {d['pf_timing_error']['mean']:.2f} % GC over {m['n_strides']} strides"
            )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(__import__("sys").argv[1:]))
