"""The default model's card (docs/reproduction.md): models beside both baselines on real and simulated
walking, in each encoder configuration, with seeds repeated, and its figures.

``card_table`` scores each model file with :func:`estimator.evaluation.evaluate.evaluate_model` (streaming
engine, both baselines on the same samples) per data set and encoder configuration; ``plot_*`` draw
the figures from it and from a ``reproduce real-cv`` result.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from estimator.evaluation.metrics import summarize_peak_rows

METHODS: tuple[str, ...] = ("model", "phase_template", "zero")


def _pooled_push_off(report: Mapping[str, Any], method: str) -> dict[str, Any]:
    rows: dict[str, list[dict[str, float]]] = {"raw": [], "delivered": []}
    for entry in report["participants"].values():
        for k in rows:
            rows[k].extend(entry[method]["push_off_rows"][k])
    return {k: summarize_peak_rows(v) for k, v in rows.items()}


def _sim_peaks(entry: Mapping[str, Any]) -> dict[str, Any]:
    """Full-stride peak errors (the peak-error report's) of one participant entry: mean |error| and bias."""
    return {
        block: {name: {"mean_abs": s["mean"], "bias": s["bias"]} for name, s in peaks.items()}
        for block, peaks in entry["peaks"].items()
    }


def card_table(
    models: Mapping[str, str | Path],
    datasets: Mapping[str, tuple[str | Path, Sequence[str] | None, Sequence[str]]],
) -> dict[str, Any]:
    """``models[label] = path``; ``datasets[label] = (folder, cohorts or None, encoder configurations)``.
    For every model, data set and encoder configuration: per participant R² and RMSE of the model and both baselines, and the
    pooled push-off (covered stance phases) and full-stride peak errors, raw and delivered."""
    from estimator.evaluation.evaluate import evaluate_model
    from estimator.runtime.artifact import load_artifact

    out: dict[str, Any] = {}
    for label, path in models.items():
        artifact = load_artifact(path)
        out[label] = {"model_id": artifact.model_id, "data": {}}
        for data_label, (folder, cohorts, encoders) in datasets.items():
            for encoder in encoders:
                report = evaluate_model(artifact, folder, cohorts, encoder=encoder)
                out[label]["data"][f"{data_label}|{encoder}"] = {
                    "participants": {
                        pid: {
                            m: {
                                "r2": e[m].get("r2"),
                                "rmse": e[m].get("rmse"),
                                "n_samples": e[m]["n_samples"],
                                "n_strides": e[m]["n_strides"],
                                "peaks": _sim_peaks(e[m]),
                            }
                            for m in METHODS
                        }
                        for pid, e in report["participants"].items()
                    },
                    "summary_r2": {m: report["summary"][m].get("r2") for m in METHODS},
                    "push_off": {m: _pooled_push_off(report, m) for m in METHODS},
                    "overlap": report["overlap"]["status"],
                }
    return out


def plot_real_cv(results: Sequence[Mapping[str, Any]], labels: Sequence[str], path: Path) -> None:
    """R² of each held-out real participant: each ``reproduce real-cv`` result (mean ± SD over its seeds)
    in each encoder configuration, beside the phase template."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[str, dict[str, list[float]]] = {}
    for result, label in zip(results, labels, strict=True):
        for fold in result["folds"]:
            for encoder, scores in fold["scores"].items():
                for pid, e in scores["participants"].items():
                    series.setdefault(f"{label}, encoder {encoder}", {}).setdefault(pid, []).append(e["model"]["r2"])
                    if encoder == "recorded" and label == labels[0]:
                        series.setdefault("phase_template", {}).setdefault(pid, []).append(e["phase_template"]["r2"])
    pids = sorted({p for s in series.values() for p in s})
    fig, ax = plt.subplots(figsize=(13, 4.2))
    width = 0.8 / len(series)
    for i, (name, by_pid) in enumerate(series.items()):
        mean = [float(np.mean(by_pid.get(p, [np.nan]))) for p in pids]
        sd = [float(np.std(by_pid.get(p, [np.nan]))) for p in pids]
        ax.bar(np.arange(len(pids)) + i * width, np.clip(mean, -0.5, None), width, yerr=sd, capsize=2, label=name)
    ax.axhline(0.85, color="k", lw=0.8, ls="--")
    ax.set_xticks(np.arange(len(pids)) + 0.4 - width / 2, pids, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(-0.5, 1.0)
    ax.set_ylabel("R² on the held-out participant (clipped at −0.5)")
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("Real walking, participants held out by folds (never trained on, never stopped on)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_stride_confidence(results: Sequence[Mapping[str, Any]], labels: Sequence[str], path: Path) -> None:
    """Each held-out stride's mean confidence against its RMSE, one panel per ``reproduce real-cv`` result
    run with ``--confidence-epochs``, with the bad-stride and low-confidence lines and the pooled AUROC."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from estimator.runtime.confidence import BAD_STRIDE_RMSE_NM_PER_KG, LOW_CONFIDENCE

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.8), sharey=True, squeeze=False)
    for ax, result, label in zip(axes[0], results, labels, strict=True):
        pooled = result["confidence"]
        rmse = np.asarray(pooled["strides"]["rmse_nm_per_kg"])
        conf = np.asarray(pooled["strides"]["confidence"])
        bad = rmse > BAD_STRIDE_RMSE_NM_PER_KG
        ax.scatter(rmse[~bad], conf[~bad], s=14, label="usable stride")
        ax.scatter(rmse[bad], conf[bad], s=14, color="tab:red", label="bad stride")
        ax.axvline(BAD_STRIDE_RMSE_NM_PER_KG, color="k", lw=0.8, ls="--")
        ax.axhline(LOW_CONFIDENCE, color="k", lw=0.8, ls=":")
        auroc = pooled.get("stride_auroc")
        ax.set_title(f"{label}\nstride AUROC {auroc:.2f}" if auroc is not None else label, fontsize=9)
        ax.set_xlabel("stride RMSE (Nm/kg)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("mean confidence of the stride")
    axes[0][0].set_ylim(-0.02, 1.02)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# The paper's PF peak timing error on its worn prototype (1.56 ± 0.95 % GC), the target.
PAPER_PF_TIMING_PCT_GC: float = 1.56


def plot_push_off_timing(
    results: Sequence[Mapping[str, Any]], labels: Sequence[str], path: Path, encoder: str = "recorded"
) -> None:
    """Each held-out push-off's delivered PF timing error, one row per ``reproduce real-cv`` result,
    with its mean and median |error| and the paper's ±``PAPER_PF_TIMING_PCT_GC``; errors past ±12 % GC sit on the edge."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from estimator.studies.reproduce_real import held_out_push_offs

    edge = 12.0
    fig, ax = plt.subplots(figsize=(8.0, 0.9 + 0.75 * len(results)))
    ax.axvspan(
        -PAPER_PF_TIMING_PCT_GC,
        PAPER_PF_TIMING_PCT_GC,
        color="tab:green",
        alpha=0.15,
        label=f"paper ±{PAPER_PF_TIMING_PCT_GC:g}",
    )
    rng = np.random.default_rng(0)
    for row, result in enumerate(results):
        rows = held_out_push_offs(result["folds"], encoder, "model", "delivered")
        errors = np.array([r["pf_timing_error"] for r in rows if r.get("pf_timing_error") is not None])
        y = row + rng.uniform(-0.18, 0.18, errors.size)
        shown = np.clip(errors, -edge, edge)
        beyond = np.abs(errors) > edge
        ax.scatter(shown[~beyond], y[~beyond], s=12, color="tab:blue")
        ax.scatter(shown[beyond], y[beyond], s=22, marker=">", color="tab:red")
        if errors.size:
            a = np.abs(errors)
            ax.text(
                edge + 1.2, row, f"mean {a.mean():.2f}\nmedian {np.median(a):.2f}\nn {a.size}", va="center", fontsize=7
            )
    ax.set_yticks(range(len(results)), labels, fontsize=8)
    ax.set_ylim(len(results) - 0.5, -0.5)
    ax.set_xlim(-edge - 0.5, edge + 5.0)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("delivered PF peak timing error (% gait cycle; > 0 late)")
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_push_off(
    models: Mapping[str, str | Path], data_dir: str | Path, path: Path, encoder: str = "recorded", n_max: int = 6
) -> None:
    """Truth, raw and delivered estimate of each model on the covered stance phases of ``data_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from estimator.data.loaded_trials import load_trials, targets_of
    from estimator.runtime.artifact import load_artifact
    from estimator.runtime.delivery import delivered_estimate
    from estimator.runtime.streaming import StreamingEstimator

    trials = load_trials(data_dir, progress=False, encoder=encoder)
    engines = {label: load_artifact(p) for label, p in models.items()}
    windows: list[tuple[Any, int, int]] = []  # (trial, first, stop) of each covered stance
    for t in trials:
        ok = np.asarray(t.prepared.gt_valid, bool) & (t.prepared.stance > 0.5)
        ok[:56] = False
        edges = np.diff(np.concatenate(([0], ok.astype(np.int8), [0])))
        starts, stops = np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()
        windows.extend((t, a, b) for a, b in zip(starts, stops, strict=True) if b - a >= 40)
    by_person: dict[str, list[tuple[Any, int, int]]] = {}
    for w in windows:
        by_person.setdefault(w[0].participant_id, []).append(w)
    # Round robin over participants, so that every person shows before anyone's second stance.
    windows = [w for rank in range(n_max) for ws in by_person.values() if rank < len(ws) for w in [ws[rank]]][:n_max]
    fig, axes = plt.subplots(1, len(windows), figsize=(2.6 * len(windows), 3.2), sharey=True, squeeze=False)
    for ax, (t, a, b) in zip(axes[0], windows, strict=True):
        lo, hi = max(int(a) - 20, 0), min(int(b) + 20, len(t.prepared.time_s))
        x = np.arange(lo, hi) / 100.0
        truth, _, _ = targets_of(t.prepared, "biological", 0)
        ax.plot(x, truth[lo:hi], "k", lw=2, label="truth")
        ax.axvspan(a / 100.0, b / 100.0, color="0.9")
        for i, (label, artifact) in enumerate(engines.items()):
            engine = StreamingEstimator(artifact, height_m=t.height_m)
            est = engine.run(t.inputs("model"))[0]
            color = f"C{i}"
            ax.plot(x, est[lo:hi], color=color, lw=1, ls=":", label=f"{label} raw")
            ax.plot(x, delivered_estimate(est)[lo:hi], color=color, lw=1.5, label=f"{label} delivered")
        ax.set_title(f"{t.participant_id}/{t.trial_id}", fontsize=7)
        ax.set_xlabel("time (s)")
    axes[0][0].set_ylabel("ankle moment (Nm/kg)")
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f"Push-off on real stance phases with ground truth (grey), encoder: {encoder}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_card(card: Mapping[str, Any], path: Path) -> None:
    """R² per participant of every data set and encoder configuration in a :func:`card_table` result:
    the previous model, the new seeds (mean ± SD) and the phase template of the first new model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(card)
    previous, new = labels[0], labels[1:]
    keys = list(card[previous]["data"])
    fig, axes = plt.subplots(1, len(keys), figsize=(3.0 * len(keys), 3.6), sharey=True, squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        pids = list(card[previous]["data"][key]["participants"])
        x = np.arange(len(pids))

        def r2(label: str, pid: str, method: str = "model", key: str = key) -> float:
            value = card[label]["data"][key]["participants"][pid][method]["r2"]
            return float("nan") if value is None else float(value)

        seeds = np.array([[r2(label, p) for p in pids] for label in new])
        ax.bar(x - 0.27, [r2(previous, p) for p in pids], 0.27, label=previous, color="C0")
        ax.bar(x, seeds.mean(axis=0), 0.27, yerr=seeds.std(axis=0), capsize=2, label="new (seeds)", color="C1")
        ax.bar(x + 0.27, [r2(new[0], p, "phase_template") for p in pids], 0.27, label="phase_template", color="0.6")
        ax.set_xticks(x, pids, rotation=45, ha="right", fontsize=7)
        data, encoder = key.split("|")
        ax.set_title(f"{data}\nencoder {encoder}", fontsize=7)
        ax.set_ylim(-0.5, 1.0)
        ax.axhline(0.85, color="k", lw=0.6, ls="--")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("R² (clipped at −0.5)")
    axes[0][0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
