"""`exostride bench streaming`: numpy ring-buffer step vs full-window torch recompute (docs/benchmarks.md).

Both run on one thread. The full-window engine keeps the last 57 raw samples, standardizes them
and runs the torch model forward on the window for every new sample, taking the last output; the
streaming engine does one :meth:`StreamingEstimator.step`. ``max_abs_diff`` is the largest
difference of torque and stance probability between the two over every timed step, plus the
warm-up against a causal torch forward from the sequence start.

A second pass times :meth:`StreamingEstimator.step_with_confidence` against a fresh plain engine,
the two alternating step by step on the same inputs: ``confidence_us_median`` and
``confidence_cost_ratio`` (its median over that pass's plain-step median, target ≤ 5: the streamed
ensemble of :mod:`estimator.runtime.confidence_ensemble`, every member's cost counted). The passes are
separate so that the third engine's cache traffic does not inflate the first pass's figures. A model
without the confidence asked for gets it for this run (``confidence_stats``: "synthetic"): PPCA
statistics fitted on the bench's own inputs, or members of the default size with random weights; the
cost does not depend on their values.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from estimator.runtime.confidence import CONFIDENCE_KINDS


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="exostride bench streaming", description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, help="model artifact (default: the shipped default model)")
    p.add_argument("--steps", type=int, default=3000, help="streaming steps to time")
    p.add_argument("--full-window-steps", type=int, default=400, help="full-window recomputes to time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--representation",
        choices=CONFIDENCE_KINDS,
        default=None,
        help="confidence representation (default: the model's, else hidden)",
    )
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    args = p.parse_args(list(argv))
    if args.steps < 100 or args.full_window_steps < 10:
        p.error("--steps must be >= 100 and --full-window-steps >= 10")
    return args


def _inputs(artifact, n: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth, gait-like raw inputs at the artifact's training scale: 1 Hz-ish sines plus noise."""
    t = np.arange(n) / 100.0
    phase = rng.uniform(0, 2 * np.pi, artifact.standardizer.mean.size)
    z = np.sin(2 * np.pi * 0.9 * t[:, None] + phase) + 0.3 * rng.standard_normal((n, phase.size))
    return artifact.standardizer.mean + artifact.standardizer.std * z


def _with_confidence(artifact, x: np.ndarray, representation: str | None):
    """The artifact with confidence statistics: its own, or fitted on ``x`` (bench-like inputs) for this run."""
    import dataclasses

    from estimator.runtime.confidence import ConfidenceStats
    from estimator.runtime.confidence_ensemble import ENSEMBLE_KEY
    from estimator.training.confidence_fit import fit_confidence

    if artifact.confidence:
        own = (
            "ensemble"
            if ENSEMBLE_KEY in artifact.confidence
            else ConfidenceStats.from_dict(artifact.confidence).representation
        )
        if representation in (None, own):
            return artifact, "model"
    if representation == "ensemble":
        with_members = fit_confidence(artifact, [x], "hidden", "bench inputs").to_dict()
        with_members[ENSEMBLE_KEY] = _random_ensemble(artifact).to_dict()
        return dataclasses.replace(artifact, confidence=with_members), "synthetic"
    stats = fit_confidence(artifact, [x], representation or "hidden", "bench inputs")
    return dataclasses.replace(artifact, confidence=stats.to_dict()), "synthetic"


def _random_ensemble(artifact):
    """Members of the default count and size with random weights: what the ensemble's step costs."""
    from estimator.runtime.confidence_ensemble import DEFAULT_MEMBER_CHANNELS, DEFAULT_MEMBERS, EnsembleSpec
    from estimator.training.tcn import TCN, TCNConfig

    hp = {**artifact.hyperparameters, "kind": "tcn1out", "n_channels": DEFAULT_MEMBER_CHANNELS}
    members = [
        {k: v.detach().numpy() for k, v in TCN(TCNConfig.from_dict(hp)).state_dict().items()}
        for _ in range(DEFAULT_MEMBERS)
    ]
    sd = artifact.standardizer
    return EnsembleSpec(members, int(hp["n_blocks"]), int(hp["kernel_size"]), sd.mean, sd.std, 1.0)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parse(argv or [])
    import torch

    from estimator.runtime.artifact import default_model_path, load_artifact
    from estimator.runtime.streaming import StreamingEstimator
    from estimator.training.tcn import TCNConfig, model_from_weights

    torch.set_num_threads(1)
    artifact = load_artifact(args.model or default_model_path())
    model = model_from_weights(TCNConfig.from_dict(artifact.hyperparameters), artifact.weights)
    # At the reference height a size-scaled engine is the network itself, as torch computes it.
    engine = StreamingEstimator(artifact, height_m=artifact.reference_height_m)
    rf = engine.receptive_field
    rng = np.random.default_rng(args.seed)
    x = _inputs(artifact, args.steps, rng)
    confident, stats_from = _with_confidence(
        artifact, _inputs(artifact, 3000, np.random.default_rng(args.seed)), args.representation
    )
    conf_engine = StreamingEstimator(confident, height_m=artifact.reference_height_m)
    mean = torch.from_numpy(artifact.standardizer.mean.astype(np.float32))[:, None]
    std = torch.from_numpy(artifact.standardizer.std.astype(np.float32))[:, None]

    def full_window(window_raw: np.ndarray) -> tuple[float, float]:
        w = (torch.from_numpy(window_raw.T.astype(np.float32)) - mean) / std
        torque, logits = model(w[None])
        p = float(torch.softmax(logits[0, :, -1], 0)[1]) if logits is not None else float("nan")
        return float(torque[0, -1]), p

    with threadpool_limits(limits=1), torch.inference_mode():
        # The two engines alternate over the same sequence, so both see the same machine load.
        ends = np.unique(np.linspace(rf - 1, args.steps - 1, args.full_window_steps).astype(int))
        stream_out = np.empty((args.steps, 2))
        stream_us = np.empty(args.steps)
        conf_out = np.empty((args.steps, 3))
        conf_us = np.empty(args.steps)
        full_out = np.empty((len(ends), 2))
        full_us = np.empty(len(ends))
        j = 0
        for t in range(args.steps):
            t0 = time.perf_counter()
            stream_out[t] = engine.step(x[t])
            stream_us[t] = (time.perf_counter() - t0) * 1e6
            if j < len(ends) and t == ends[j]:
                t0 = time.perf_counter()
                full_out[j] = full_window(x[t - rf + 1 : t + 1])
                full_us[j] = (time.perf_counter() - t0) * 1e6
                j += 1
        # Second pass: the step with confidence against a fresh plain engine, alternating.
        plain_engine = StreamingEstimator(artifact, height_m=artifact.reference_height_m)
        plain_us = np.empty(args.steps)
        for t in range(args.steps):
            t0 = time.perf_counter()
            plain_engine.step(x[t])
            plain_us[t] = (time.perf_counter() - t0) * 1e6
            t0 = time.perf_counter()
            conf_out[t] = conf_engine.step_with_confidence(x[t])
            conf_us[t] = (time.perf_counter() - t0) * 1e6
        # Warm-up: the first rf-1 outputs against the causal forward from the sequence start.
        warm = (torch.from_numpy(x[: rf - 1].T.astype(np.float32)) - mean) / std
        torque_w, logits_w = model(warm[None])
        warm_ref = np.stack(
            [
                torque_w[0].numpy(),
                torch.softmax(logits_w[0], 0)[1].numpy() if logits_w is not None else np.full(rf - 1, np.nan),
            ],
            axis=1,
        )
    diffs = np.concatenate(
        [np.abs(stream_out[ends] - full_out).ravel(), np.abs(stream_out[: rf - 1] - warm_ref).ravel()]
    )
    result = {
        "full_window_us_median": round(float(np.median(full_us)), 2),
        "full_window_us_p99": round(float(np.percentile(full_us, 99)), 2),
        "streaming_us_median": round(float(np.median(stream_us)), 2),
        "streaming_us_p99": round(float(np.percentile(stream_us, 99)), 2),
        "speedup": round(float(np.median(full_us) / np.median(stream_us)), 2),
        "max_abs_diff": float(np.nanmax(diffs)),
        "confidence_us_median": round(float(np.median(conf_us)), 2),
        "confidence_us_p99": round(float(np.percentile(conf_us, 99)), 2),
        "confidence_plain_us_median": round(float(np.median(plain_us)), 2),
        "confidence_cost_ratio": round(float(np.median(conf_us) / np.median(plain_us)), 3),
        "confidence_representation": conf_engine.confidence_representation,
        "confidence_stats": stats_from,
        "confidence_mean": round(float(np.nanmean(conf_out[:, 2])), 3),
        # The confidence engine's estimates equal the plain engine's: confidence is read-only.
        "confidence_estimate_diff": float(np.nanmax(np.abs(conf_out[:, :2] - stream_out))),
        "model_id": artifact.model_id,
        "kind": artifact.kind,
        "steps": args.steps,
        "full_window_steps": len(ends),
        "threads": 1,
    }
    if not args.json:
        print(
            f"streaming {result['streaming_us_median']} µs vs full window {result['full_window_us_median']} µs per sample"
        )
        print(
            f"with confidence {result['confidence_us_median']} µs ({result['confidence_cost_ratio']}× the plain step)"
        )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(__import__("sys").argv[1:]))
