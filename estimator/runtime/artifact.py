"""The model artifact: one torch-free ``.npz`` file with weights and a JSON metadata blob.

Layout: every weight array under ``weight/<torch state_dict name>`` (float32) and ``metadata``, the
UTF-8 bytes of a JSON object (model_id, kind, hyperparameters, channels, standardizer, fingerprint,
training_trials, baselines, confidence, metrics, created_utc, provenance). ``numpy.load(..., allow_pickle=False)``
reads it, so run-time inference needs numpy only.

``fingerprint`` is one hash over all training trials; ``training_trials`` lists each trial with
the SHA-256 of its file, so ``exostride evaluate`` can tell which evaluation trials the model was
trained on. ``baselines`` holds the phase template fitted on the training targets. ``confidence``
holds the training statistics of the run-time confidence (:class:`estimator.runtime.confidence.ConfidenceStats`).
All three are absent (empty) in models written before they existed; a model without ``confidence``
streams NaN confidence ("unknown").
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from estimator.runtime.channels import ALL_IMU_CHANNELS, MODEL_CHANNELS
from estimator.runtime.confidence import ConfidenceStats
from estimator.runtime.standardizer import Standardizer

FORMAT_VERSION = 1
_WEIGHT_PREFIX = "weight/"
_METADATA_KEY = "metadata"
MODEL_KINDS: tuple[str, ...] = ("tcn1out", "tcn2out")
TRAINING_TRIAL_KEYS: tuple[str, ...] = ("participant_id", "trial_id", "sha256")


class ArtifactError(ValueError):
    """A model file that cannot be read as an ExoStride artifact."""


def default_model_path() -> Path:
    """The shipped default model, ``estimator/models/default.npz``."""
    return Path(__file__).resolve().parents[1] / "models" / "default.npz"


def utc_now_iso() -> str:
    return datetime.now(UTC).replace(microsecond=0).isoformat()


def data_fingerprint(entries: Iterable[tuple[str, str, str]]) -> str:
    """SHA-256 over sorted (participant_id, trial_id, file sha256) triples of the training data."""
    h = hashlib.sha256()
    for participant_id, trial_id, file_hash in sorted(entries):
        h.update(f"{participant_id}\t{trial_id}\t{file_hash}\n".encode())
    return h.hexdigest()


def training_trial_entries(entries: Iterable[tuple[str, str, str]]) -> list[dict[str, str]]:
    """The per-trial fingerprints of (participant_id, trial_id, file sha256) triples, sorted."""
    return [dict(zip(TRAINING_TRIAL_KEYS, e, strict=True)) for e in sorted(set(entries))]


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class ModelArtifact:
    """A trained TCN with everything needed to run it on raw sensor samples."""

    kind: str
    hyperparameters: dict[str, Any]
    channels: tuple[str, ...]
    standardizer: Standardizer
    weights: dict[str, np.ndarray]
    fingerprint: str
    metrics: dict[str, Any] = field(default_factory=dict)
    created_utc: str = field(default_factory=utc_now_iso)
    model_id: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    # One {"participant_id", "trial_id", "sha256"} per training trial (pretraining included).
    training_trials: list[dict[str, str]] = field(default_factory=list)
    # Baselines fitted on the training data, e.g. {"phase_template": PhaseTemplate.to_dict()}.
    baselines: dict[str, Any] = field(default_factory=dict)
    # ConfidenceStats.to_dict() of the training data (estimator.runtime.confidence); empty: no confidence.
    confidence: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise ArtifactError(f"unknown model kind {self.kind!r}; expected one of {MODEL_KINDS}")
        self.channels = tuple(self.channels)
        self.weights = {k: np.asarray(v, dtype=np.float32) for k, v in self.weights.items()}
        for i, entry in enumerate(self.training_trials):
            if not isinstance(entry, Mapping):
                raise ArtifactError(f"training_trials[{i}] is not an object: {entry!r}")
            missing = [k for k in TRAINING_TRIAL_KEYS if not isinstance(entry.get(k), str)]
            if missing:
                raise ArtifactError(f"training_trials[{i}] lacks text field(s) {missing}")
        if self.confidence:
            try:
                ConfidenceStats.from_dict(self.confidence)
            except ValueError as exc:
                raise ArtifactError(f"confidence: {exc}") from exc
        if not self.model_id:
            stamp = self.created_utc.replace("-", "").replace(":", "")[:15]
            self.model_id = f"{self.kind}-{self.fingerprint[:8]}-{stamp}"

    @property
    def input_set(self) -> str:
        """The trial inputs it reads: ``model`` (the model channels) or ``imu27`` (all IMU channels)."""
        if tuple(self.channels) == tuple(MODEL_CHANNELS):
            return "model"
        if tuple(self.channels) == tuple(ALL_IMU_CHANNELS):
            return "imu27"
        raise ValueError(f"model {self.model_id}: unsupported channel list {list(self.channels)[:3]}…")

    @property
    def reference_height_m(self) -> float | None:
        """The height of the walker whose moment a size-scaled model estimates (estimator.runtime.body_size);
        None: the model estimates the participant's moment per body mass directly (every older model)."""
        value = self.provenance.get("reference_height_m")
        return None if value is None else float(value)

    def metadata(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "model_id": self.model_id,
            "kind": self.kind,
            "hyperparameters": self.hyperparameters,
            "channels": list(self.channels),
            "standardizer": self.standardizer.to_dict(),
            "fingerprint": self.fingerprint,
            "training_trials": self.training_trials,
            "baselines": self.baselines,
            "confidence": self.confidence,
            "metrics": self.metrics,
            "created_utc": self.created_utc,
            "provenance": self.provenance,
        }

    def save(self, path: str | Path) -> Path:
        """Write atomically (temporary file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        blob = np.frombuffer(json.dumps(self.metadata(), sort_keys=True).encode("utf-8"), dtype=np.uint8)
        arrays = {_WEIGHT_PREFIX + k: v for k, v in self.weights.items()}
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        os.close(fd)
        try:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, allow_pickle=False, **{_METADATA_KEY: blob, **arrays})
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return path


def load_artifact(path: str | Path) -> ModelArtifact:
    """Read an artifact written by :meth:`ModelArtifact.save`; no torch needed."""
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{path}: model file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            if _METADATA_KEY not in npz.files:
                raise ArtifactError(f"{path}: not an ExoStride model (no metadata entry)")
            meta = json.loads(npz[_METADATA_KEY].tobytes().decode("utf-8"))
            weights = {k[len(_WEIGHT_PREFIX) :]: npz[k] for k in npz.files if k.startswith(_WEIGHT_PREFIX)}
    except ArtifactError:
        raise
    except Exception as exc:  # zipfile / json / numpy format errors
        raise ArtifactError(f"{path}: cannot read model file: {exc}") from exc
    return _from_metadata(meta, weights, str(path))


def _from_metadata(meta: Mapping[str, Any], weights: dict[str, np.ndarray], source: str) -> ModelArtifact:
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise ArtifactError(f"{source}: unsupported model format version {version!r} (expected {FORMAT_VERSION})")
    missing = [k for k in ("kind", "hyperparameters", "channels", "standardizer", "fingerprint") if k not in meta]
    if missing:
        raise ArtifactError(f"{source}: metadata lacks {missing}")
    if not weights:
        raise ArtifactError(f"{source}: model file holds no weights")
    return ModelArtifact(
        kind=meta["kind"],
        hyperparameters=dict(meta["hyperparameters"]),
        channels=tuple(meta["channels"]),
        standardizer=Standardizer.from_dict(meta["standardizer"]),
        weights=weights,
        fingerprint=meta["fingerprint"],
        metrics=dict(meta.get("metrics", {})),
        created_utc=meta.get("created_utc", ""),
        model_id=meta.get("model_id", ""),
        provenance=dict(meta.get("provenance", {})),
        training_trials=list(meta.get("training_trials", [])),
        baselines=dict(meta.get("baselines", {})),
        confidence=dict(meta.get("confidence", {})),
    )
