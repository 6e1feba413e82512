"""Sample-by-sample TCN inference on numpy alone (docs/reproduction.md), for the 100 Hz control loop.

Each dilated causal convolution keeps a ring buffer of its last (k-1)·d inputs plus the current one.
A step writes the new input row straight into the buffer (as the ``out=`` of the operation that
produces it), gathers the k taps with a precomputed index row, and does one matrix-vector product
with the weights flattened to (out, k·(in+1)); every buffer row carries a constant 1 so that the
bias rides in the same product. Block 0's 1×1 residual projection is stacked under its first
convolution's weights. Buffers start at zero, which is exactly the per-layer causal zero padding
the torch model applies from the start of a sequence, so the first 56 outputs (the warm-up) equal
what the model computes at the start of a trial.

:meth:`StreamingEstimator.step_with_confidence` adds the run-time confidence of
:mod:`estimator.confidence` (distance of the last hidden layer, or of the recent inputs, to the
training data) at the cost of one small extra matrix-vector product.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimator.artifact import ModelArtifact
from estimator.confidence import ConfidenceMonitor, ConfidenceStats, representation_dim


@dataclass
class _CausalConv:
    """One dilated causal convolution with its ring buffer."""

    weight: np.ndarray  # (rows, k·(in+1)): tap j (oldest first), input i at column j·(in+1) + i; bias on the newest 1
    buffer: np.ndarray  # (span, in+1) ring of inputs, last column constant 1
    taps: np.ndarray  # (span, k) buffer rows of the k taps for each newest row
    gathered: np.ndarray  # (k, in+1) scratch
    out: np.ndarray  # (rows,)
    n_in: int
    pos: int = 0

    @classmethod
    def from_torch(
        cls,
        weight: np.ndarray,
        bias: np.ndarray,
        dilation: int,
        dtype: np.dtype,
        residual: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> _CausalConv:
        """``residual`` (w (out, in), b (out,)): a 1×1 convolution of the current input, as extra rows."""
        _, in_ch, k = weight.shape
        blocks = [(weight.astype(np.float64), bias.astype(np.float64))]
        if residual is not None:
            res_w = np.zeros((residual[0].shape[0], in_ch, k))
            res_w[:, :, k - 1] = residual[0]  # acts on the newest tap only
            blocks.append((res_w, residual[1].astype(np.float64)))
        w = np.concatenate([b[0] for b in blocks])
        rows = w.shape[0]
        flat = np.zeros((rows, k, in_ch + 1))
        flat[:, :, :in_ch] = w.transpose(0, 2, 1)
        flat[:, k - 1, in_ch] = np.concatenate([b[1] for b in blocks])
        span = (k - 1) * dilation + 1
        # Tap j (oldest first) of the input written at row p sits at row p - (k-1-j)·d.
        taps = (np.arange(span)[:, None] - (k - 1 - np.arange(k))[None, :] * dilation) % span
        buffer = np.zeros((span, in_ch + 1), dtype)
        buffer[:, in_ch] = 1.0
        return cls(
            np.asfortranarray(flat.reshape(rows, -1), dtype=dtype),
            buffer,
            taps.astype(np.intp),
            np.zeros((k, in_ch + 1), dtype),
            np.zeros(rows, dtype),
            in_ch,
        )

    def __post_init__(self) -> None:
        self._rows = [self.buffer[p, : self.n_in] for p in range(len(self.buffer))]
        self._flat = self.gathered.reshape(-1)
        self._span = len(self.buffer)

    def input_row(self) -> np.ndarray:
        """Where the next input goes (a view into the ring buffer)."""
        return self._rows[self.pos]

    def convolve(self) -> np.ndarray:
        """Output for the input just written to :meth:`input_row`; advances the ring."""
        pos = self.pos
        np.take(self.buffer, self.taps[pos], axis=0, out=self.gathered, mode="clip")
        self.pos = pos + 1 if pos + 1 < self._span else 0
        return np.dot(self.weight, self._flat, out=self.out)

    def reset(self) -> None:
        self.buffer[:, : self.n_in] = 0.0
        self.pos = 0


class StreamingEstimator:
    """Ring-buffer TCN: ``step(raw features) -> (torque_nm_per_kg, p_stance)``.

    ``p_stance`` is NaN for TCN1OUT models. ``dtype`` float32 (default) keeps a step cheap and
    agrees with the float32 torch forward to ~1e-6; float64 is available for reference runs.
    ``step_with_confidence`` also returns the confidence in [0, 1], NaN while unknown (warm-up, or
    ``has_confidence`` False: the artifact has no confidence statistics).
    """

    def __init__(self, artifact: ModelArtifact, dtype: type = np.float32) -> None:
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
        self._dtype = np.dtype(dtype)
        self._mean = np.asarray(artifact.standardizer.mean, dtype=np.float64)
        self._std = np.asarray(artifact.standardizer.std, dtype=np.float64)
        if self._mean.shape != (self.n_inputs,):
            raise ValueError(f"standardizer has {self._mean.size} channels, the model {self.n_inputs}")
        w = artifact.weights
        try:
            self._blocks = [self._conv_pair(w, i) for i in range(self.n_blocks)]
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
        self._h = np.zeros(self.n_channels, self._dtype)
        self._diff = np.zeros(self.n_inputs)
        self._n_seen = 0
        self._monitor: ConfidenceMonitor | None = None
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
                self._window = self._blocks[0][0].buffer[:, : self.n_inputs]
                self._features = np.zeros(dim, self._dtype)
                n = self.n_inputs
                self._feature_parts = (self._features[:n], self._features[n : 2 * n], self._features[2 * n :])

    def _conv_pair(self, w: dict[str, np.ndarray], i: int) -> tuple[_CausalConv, _CausalConv, bool]:
        d, p = 2**i, f"blocks.{i}."
        down = None
        if p + "downsample.weight" in w:
            down = (w[p + "downsample.weight"][:, :, 0].astype(np.float64), w[p + "downsample.bias"].astype(np.float64))
        conv1 = _CausalConv.from_torch(w[p + "conv1.weight"], w[p + "conv1.bias"], d, self._dtype, down)
        conv2 = _CausalConv.from_torch(w[p + "conv2.weight"], w[p + "conv2.bias"], d, self._dtype)
        return conv1, conv2, down is not None

    @property
    def warmed_up(self) -> bool:
        """True once 56 samples are buffered: from the next step on, the output's whole receptive field is real data."""
        return self._n_seen >= self.receptive_field - 1

    def reset(self) -> None:
        """Forget all history (zero buffers), as at the start of a trial."""
        for conv1, conv2, _ in self._blocks:
            conv1.reset()
            conv2.reset()
        self._n_seen = 0
        if self._monitor is not None:
            self._monitor.reset()

    @property
    def has_confidence(self) -> bool:
        """Whether the artifact carries confidence statistics (else the confidence is always NaN)."""
        return self._monitor is not None

    @property
    def confidence_representation(self) -> str | None:
        return None if self._monitor is None else self._monitor.stats.representation

    def step_with_confidence(self, features_raw: np.ndarray) -> tuple[float, float, float]:
        """:meth:`step` plus the confidence of this estimate (module docstring of estimator.confidence)."""
        torque, p_stance = self.step(features_raw)
        monitor = self._monitor
        if monitor is None or self._n_seen < self.receptive_field:
            return torque, p_stance, math.nan
        if monitor.stats.representation == "hidden":
            return torque, p_stance, monitor.update(self._h)
        current, mean, sd = self._feature_parts
        current[:] = self._blocks[0][0].buffer[self._blocks[0][0].pos - 1, : self.n_inputs]
        np.mean(self._window, axis=0, out=mean)
        np.std(self._window, axis=0, out=sd)
        return torque, p_stance, monitor.update(self._features)

    def step(self, features_raw: np.ndarray) -> tuple[float, float]:
        x = np.asarray(features_raw, dtype=np.float64)
        if x.shape != (self.n_inputs,):
            raise ValueError(f"expected {self.n_inputs} features, got shape {x.shape}")
        if not math.isfinite(x.sum()):
            raise ValueError(f"non-finite model input at feature index {np.flatnonzero(~np.isfinite(x)).tolist()}")
        n = self.n_channels
        blocks = self._blocks
        np.divide(np.subtract(x, self._mean, out=self._diff), self._std, out=blocks[0][0].input_row())
        last = len(blocks) - 1
        for i, (conv1, conv2, projected) in enumerate(blocks):
            block_in = conv1.input_row()
            a = conv1.convolve()
            np.maximum(a[:n], 0.0, out=conv2.input_row())
            z = conv2.convolve()
            np.maximum(z, 0.0, out=z)
            z += a[n:] if projected else block_in
            np.maximum(z, 0.0, out=blocks[i + 1][0].input_row() if i < last else self._h)
        self._n_seen += 1
        heads = (self._head_w @ self._h).tolist()
        torque = heads[0] + self._head_b[0]
        if self.kind != "tcn2out":
            return torque, math.nan
        return torque, _sigmoid(heads[1] + self._head_b[1])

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
