"""Sample-by-sample TCN inference on numpy alone (docs/reproduction.md), for the 100 Hz control loop.

The residual blocks run on ring buffers (:class:`estimator.runtime.causal_conv.CausalStack`: one
matrix-vector product per dilated convolution). Buffers start at zero, which is exactly the
per-layer causal zero padding the torch model applies from the start of a sequence, so the first
56 outputs (the warm-up) equal what the model computes at the start of a trial.

:meth:`StreamingEstimator.step_with_confidence` adds the run-time confidence: for a model with
ensemble members, their spread around the estimate (:mod:`estimator.runtime.confidence_ensemble`, the members
streamed side by side, about the cost of one more plain step); otherwise the distance of the last
hidden layer, or of the recent inputs, to the training data (:mod:`estimator.runtime.confidence`, one small
extra matrix-vector product).
"""

from __future__ import annotations

import math

import numpy as np

from estimator.runtime.artifact import ModelArtifact
from estimator.runtime.body_size import size_factor
from estimator.runtime.causal_conv import CausalStack
from estimator.runtime.confidence import ConfidenceMonitor, ConfidenceStats, representation_dim
from estimator.runtime.confidence_ensemble import EnsembleMonitor, ensemble_of


class StreamingEstimator:
    """Ring-buffer TCN: ``step(raw features) -> (torque_nm_per_kg, p_stance)``.

    ``p_stance`` is NaN for TCN1OUT models. ``dtype`` float32 (default) keeps a step cheap and
    agrees with the float32 torch forward to ~1e-6; float64 is available for reference runs.
    ``step_with_confidence`` also returns the confidence in [0, 1], NaN while unknown (warm-up, or
    ``has_confidence`` False: the artifact has no confidence statistics). A size-scaled model
    (``artifact.reference_height_m``) needs the participant's height, here or by :meth:`set_height`.
    """

    def __init__(self, artifact: ModelArtifact, dtype: type = np.float32, height_m: float | None = None) -> None:
        hp = artifact.hyperparameters
        self.kind = artifact.kind
        self.model_id = artifact.model_id
        self.kernel_size = int(hp["kernel_size"])
        self.n_blocks = int(hp["n_blocks"])
        self.n_inputs = int(hp["n_inputs"])
        self.n_channels = int(hp["n_channels"])
        if len(artifact.channels) != self.n_inputs:
            raise ValueError(
                f"artifact lists {len(artifact.channels)} channels but the model has {self.n_inputs} inputs"
            )
        self.receptive_field = 1 + 2 * (self.kernel_size - 1) * sum(2**i for i in range(self.n_blocks))
        self.reference_height_m = artifact.reference_height_m
        self.height_m: float | None = None
        self._size: float | None = 1.0  # None: a size-scaled model without a height, which cannot step
        self.set_height(height_m)
        self._dtype = np.dtype(dtype)
        self._mean = np.asarray(artifact.standardizer.mean, dtype=np.float64)
        self._std = np.asarray(artifact.standardizer.std, dtype=np.float64)
        if self._mean.shape != (self.n_inputs,):
            raise ValueError(f"standardizer has {self._mean.size} channels, the model {self.n_inputs}")
        w = artifact.weights
        try:
            self._stack = CausalStack(w, self.n_blocks, self._dtype)
            head_w = [w["torque_head.weight"][0, :, 0].astype(np.float64)]
            head_b = [float(w["torque_head.bias"][0])]
            if self.kind == "tcn2out":
                sw, sb = w["stance_head.weight"][:, :, 0].astype(np.float64), w["stance_head.bias"].astype(np.float64)
                # softmax over the 2 logits = sigmoid of their difference (class 1 is stance).
                head_w.append(sw[1] - sw[0])
                head_b.append(float(sb[1] - sb[0]))
        except KeyError as exc:
            raise ValueError(f"artifact {artifact.model_id} lacks weight {exc}") from exc
        self._head_w = np.ascontiguousarray(np.vstack(head_w), dtype=self._dtype)
        self._head_b = [float(b) for b in head_b]
        self._h = self._stack.hidden
        self._diff = np.zeros(self.n_inputs)
        self._n_seen = 0
        self._monitor: ConfidenceMonitor | None = None
        self._ensemble: EnsembleMonitor | None = None
        self._ensemble_seen = self._ensemble_synced = 0  # inputs the members saw; engine step at their last
        spec = ensemble_of(artifact.confidence)
        if spec is not None:
            if spec.n_inputs != self.n_inputs:
                raise ValueError(f"artifact {artifact.model_id}: ensemble members read {spec.n_inputs} inputs")
            self._ensemble = EnsembleMonitor(spec, self._dtype)
        if artifact.confidence:
            stats = ConfidenceStats.from_dict(artifact.confidence)
            dim = representation_dim(stats.representation, self.n_inputs, self.n_channels)
            if stats.dim != dim:
                raise ValueError(
                    f"artifact {artifact.model_id}: confidence statistics have {stats.dim} values, "
                    f"its {stats.representation!r} representation {dim}"
                )
            self._monitor = ConfidenceMonitor(stats, self._dtype)
            if stats.representation == "inputs":
                # The first convolution's ring buffer holds the last kernel_size standardized inputs.
                self._window = self._stack.blocks[0][0].buffer[:, : self.n_inputs]
                self._features = np.zeros(dim, self._dtype)
                n = self.n_inputs
                self._feature_parts = (self._features[:n], self._features[n : 2 * n], self._features[2 * n :])

    def set_height(self, height_m: float | None) -> None:
        """The participant's height (m), which a size-scaled model scales its estimate by; ignored by
        other models. None leaves a size-scaled model unusable until it is set."""
        self.height_m = height_m
        if self.reference_height_m is not None:
            self._size = None if height_m is None else size_factor(height_m, self.reference_height_m)

    @property
    def warmed_up(self) -> bool:
        """True once 56 samples are buffered: from the next step on, the output's whole receptive field is real data."""
        return self._n_seen >= self.receptive_field - 1

    def reset(self) -> None:
        """Forget all history (zero buffers), as at the start of a trial."""
        self._stack.reset()
        self._n_seen = 0
        self._ensemble_seen = self._ensemble_synced = 0
        if self._monitor is not None:
            self._monitor.reset()
        if self._ensemble is not None:
            self._ensemble.reset()

    @property
    def has_confidence(self) -> bool:
        """Whether the artifact carries confidence statistics (else the confidence is always NaN)."""
        return self._monitor is not None or self._ensemble is not None

    @property
    def confidence_representation(self) -> str | None:
        if self._ensemble is not None:
            return "ensemble"
        return None if self._monitor is None else self._monitor.stats.representation

    def step_with_confidence(self, features_raw: np.ndarray) -> tuple[float, float, float]:
        """:meth:`step` plus the confidence of this estimate: the ensemble's where the artifact has
        members (estimator.runtime.confidence_ensemble), else the training-distance one (estimator.runtime.confidence)."""
        torque, p_stance = self.step(features_raw)
        if self._ensemble is not None:
            if self._ensemble_synced != self._n_seen - 1:  # plain steps in between: the members missed inputs
                self._ensemble.reset()
                self._ensemble_seen = 0
            confidence = self._ensemble.update(features_raw, torque / self._size_or_raise())  # the members' units
            self._ensemble_seen += 1
            self._ensemble_synced = self._n_seen
            if self._ensemble_seen < self.receptive_field:
                return torque, p_stance, math.nan
            return torque, p_stance, confidence
        monitor = self._monitor
        if monitor is None or self._n_seen < self.receptive_field:
            return torque, p_stance, math.nan
        if monitor.stats.representation == "hidden":
            return torque, p_stance, monitor.update(self._h)
        current, mean, sd = self._feature_parts
        current[:] = self._stack.blocks[0][0].buffer[self._stack.blocks[0][0].pos - 1, : self.n_inputs]
        np.mean(self._window, axis=0, out=mean)
        np.std(self._window, axis=0, out=sd)
        return torque, p_stance, monitor.update(self._features)

    def step(self, features_raw: np.ndarray) -> tuple[float, float]:
        x = np.asarray(features_raw, dtype=np.float64)
        if x.shape != (self.n_inputs,):
            raise ValueError(f"expected {self.n_inputs} features, got shape {x.shape}")
        if not math.isfinite(x.sum()):
            raise ValueError(f"non-finite model input at feature index {np.flatnonzero(~np.isfinite(x)).tolist()}")
        size = self._size_or_raise()
        stack = self._stack
        np.divide(np.subtract(x, self._mean, out=self._diff), self._std, out=stack.input_row())
        stack.push()
        self._n_seen += 1
        heads = (self._head_w @ self._h).tolist()
        torque = (heads[0] + self._head_b[0]) * size
        if self.kind != "tcn2out":
            return torque, math.nan
        return torque, _sigmoid(heads[1] + self._head_b[1])

    def _size_or_raise(self) -> float:
        if self._size is None:
            raise ValueError(
                f"model {self.model_id} estimates the moment of a {self.reference_height_m:g}-m walker and scales it "
                "by the participant's height: give the height (StreamingEstimator(..., height_m=…) or set_height)"
            )
        return self._size

    def run(self, features_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step through a (T, n_inputs) array; returns (torque, p_stance) arrays of length T."""
        torque = np.empty(len(features_raw))
        p_stance = np.empty(len(features_raw))
        for t, row in enumerate(features_raw):
            torque[t], p_stance[t] = self.step(row)
        return torque, p_stance

    def run_with_confidence(self, features_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step through a (T, n_inputs) array; returns (torque, p_stance, confidence) arrays of length T."""
        out = np.empty((len(features_raw), 3))
        for t, row in enumerate(features_raw):
            out[t] = self.step_with_confidence(row)
        return out[:, 0], out[:, 1], out[:, 2]


def _sigmoid(z: float) -> float:
    if z >= 0.0:
        return 1.0 / (1.0 + float(np.exp(-z)))
    e = float(np.exp(z))
    return e / (1.0 + e)
