"""Trials loaded for a model: a folder's trials read and prepared with their provenance, the model's
input sets and its targets (net or biological moment, with an optional lead). Shared by training
and evaluation; numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from estimator.data.dataset import PARTICIPANTS_FILE, Dataset, Participant
from estimator.data.preprocess import prepare_trial
from estimator.data.trial import read_trial, trial_id_of
from estimator.runtime import channels
from estimator.runtime.artifact import file_sha256
from estimator.runtime.body_size import size_factor

# net: the inverse-dynamics ankle moment (the paper's target); biological: net − assist / body mass.
TARGETS: tuple[str, ...] = ("net", "biological")


# --- Protocol: data loading, pretraining, fine-tuning, evaluation ------------------------------

INPUT_SETS: tuple[str, ...] = ("model", "imu27")


@dataclass(frozen=True)
class LoadedTrial:
    """A prepared trial with the provenance the artifact fingerprint needs."""

    prepared: Any  # estimator.data.preprocess.PreparedTrial
    cohort: str
    file_sha256: str
    speed_mps: float = math.nan  # median treadmill speed (the normative baseline's fallback)
    height_m: float = math.nan  # the participant's (a size-scaled model's scale)

    @property
    def participant_id(self) -> str:
        return self.prepared.participant_id

    @property
    def trial_id(self) -> str:
        return self.prepared.trial_id

    def inputs(self, input_set: str) -> np.ndarray:
        channel_names(input_set)  # validates the name
        return self.prepared.x_model if input_set == "model" else self.prepared.x_imu27


def dataset_dirs(data_dir: str | Path) -> list[Path]:
    """``data_dir`` itself when it is a dataset, else its sub-folders that are datasets."""

    root = Path(data_dir)
    if not root.is_dir():
        raise ValueError(f"{root}: data folder not found")
    if (root / PARTICIPANTS_FILE).is_file():
        return [root]
    found = sorted(d for d in root.iterdir() if d.is_dir() and (d / PARTICIPANTS_FILE).is_file())
    if not found:
        raise ValueError(f"{root}: neither a dataset ({PARTICIPANTS_FILE}) nor a folder of datasets")
    return found


def load_trials(
    data_dir: str | Path,
    cohorts: Sequence[str] | None = None,
    progress: bool = True,
    encoder: str = "recorded",
) -> list[LoadedTrial]:
    """Read and prepare every trial of the given cohorts (all when None) under ``data_dir``;
    ``encoder`` is where the encoder channel comes from (``preprocess.ENCODER_SOURCES``)."""

    jobs: list[tuple[Participant, Path]] = []
    present: set[str] = set()
    for folder in dataset_dirs(data_dir):
        ds = Dataset(folder)
        for p in ds.participants:
            present.add(p.cohort)
            if cohorts is None or p.cohort in cohorts:
                jobs.extend((p, path) for path in ds.trial_paths(p.participant_id))
    if not jobs:
        held = f"; its participants are {', '.join(sorted(present))}" if present else ""
        raise ValueError(f"{data_dir}: no trials of cohort(s) {', '.join(cohorts or ['any'])}{held}")
    out = []
    for p, path in tqdm(jobs, desc="load trials", unit="trial", disable=not progress, leave=False):
        df = read_trial(path)
        prepared = prepare_trial(df, p, trial_id_of(path), encoder)
        speed_mps = float(np.median(df[channels.SPEED].to_numpy(dtype=np.float64)))
        out.append(LoadedTrial(prepared, p.cohort, file_sha256(path), speed_mps, p.height_m))
    return out


def size_normalized(trials: Sequence[LoadedTrial], reference_height_m: float | None) -> list[LoadedTrial]:
    """The trials with their moments as a walker of ``reference_height_m`` would develop them
    (× reference / height, estimator.runtime.body_size): what a size-scaled model learns; None: unchanged."""
    if reference_height_m is None:
        return list(trials)
    out = []
    for t in trials:
        k = 1.0 / size_factor(t.height_m, reference_height_m)
        p = t.prepared
        biological = None if p.y_biological_nm_per_kg is None else p.y_biological_nm_per_kg * np.float32(k)
        prepared = replace(p, y_nm_per_kg=p.y_nm_per_kg * np.float32(k), y_biological_nm_per_kg=biological)
        out.append(replace(t, prepared=prepared))
    return out


def participants_of(trials: Sequence[LoadedTrial]) -> list[str]:
    return sorted({t.participant_id for t in trials})


def channel_names(input_set: str) -> tuple[str, ...]:
    if input_set not in INPUT_SETS:
        raise ValueError(f"input set must be one of {INPUT_SETS}, got {input_set!r}")
    return channels.MODEL_CHANNELS if input_set == "model" else channels.ALL_IMU_CHANNELS


def targets_of(prepared: Any, target: str = "net", lead_samples: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(moment target, stance, valid) of a prepared trial for a model trained on ``target``.

    With a lead the target at t is the moment at t + lead (the model anticipates the delay of the
    assist filter and actuator); the last ``lead`` samples have no target and are invalid. Stance
    stays at t. ``valid`` is the trial's gt_valid, needed both at t and at t + lead.
    """
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    if lead_samples < 0:
        raise ValueError(f"lead must be >= 0 samples, got {lead_samples}")
    y = prepared.y_nm_per_kg if target == "net" else prepared.y_biological_nm_per_kg
    if y is None:
        raise ValueError(f"trial {prepared.participant_id}/{prepared.trial_id} has no {target} moment")
    n = len(y)
    valid = np.ones(n, bool) if prepared.gt_valid is None else np.asarray(prepared.gt_valid, bool)
    if lead_samples:
        y = np.concatenate([y[lead_samples:], np.zeros(min(lead_samples, n), np.float32)])
        ahead = np.zeros(n, bool)
        ahead[: max(n - lead_samples, 0)] = valid[lead_samples:]
        valid = valid & ahead
    return np.asarray(y, np.float32), np.asarray(prepared.stance, np.float32), valid
