"""Batches and losses of the two-task TCN: the masked torque and stance losses, the EMA loss
balancer of TCN2OUT, and the batch source that serves sequence chunks or windows.

The torque loss is the MSE, or with a push-off weight ``W`` > 0 the weighted MSE
``mean((1 + W·max(y, 0))·(ŷ − y)²)``: samples count more the larger the plantarflexion moment they
should be, so that push-off, a few samples of a stride, weighs more against swing and early stance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from estimator.data.windows import Chunks
from estimator.training.tcn import TCN


class EMALossBalancer:
    """``EMA_k ← α·L_k + (1−α)·EMA_k`` (detached, initialised from the first batch); loss = Σ L_k / EMA_k."""

    def __init__(self, alpha: float = 0.9) -> None:
        self.alpha = alpha
        self.ema: list[torch.Tensor] | None = None

    def __call__(self, losses: Sequence[torch.Tensor]) -> torch.Tensor:
        if not losses:
            raise ValueError("no losses to balance")
        detached = [loss.detach() for loss in losses]
        if self.ema is None:
            self.ema = detached
        else:
            if len(detached) != len(self.ema):
                raise ValueError(f"expected {len(self.ema)} losses, got {len(detached)}")
            self.ema = [self.alpha * d + (1.0 - self.alpha) * e for d, e in zip(detached, self.ema, strict=True)]
        terms = [loss / ema for loss, ema in zip(losses, self.ema, strict=True)]
        return sum(terms[1:], terms[0])


@dataclass
class Batch:
    """Model inputs and targets of one batch. Sequence batches keep the time axis and a mask."""

    x: torch.Tensor  # (B, C, L)
    y: torch.Tensor  # (B, L) or (B,)
    stance: torch.Tensor  # (B, L) or (B,)
    mask: torch.Tensor | None  # (B, L) bool for sequence batches, None for windows (last output)
    push_off_weight: float = 0.0  # W of the torque loss (module docstring); 0: the plain MSE


def task_losses(model: torch.nn.Module, batch: Batch, reduction: str = "mean") -> list[torch.Tensor]:
    """Per-task losses over the windows of a batch, means (or ``reduction="sum"``): [MSE] or [MSE, cross-entropy]."""
    torque, logits = model(batch.x)
    if batch.mask is None:  # explicit windows: the last output is the window's estimate
        torque = torque[:, -1]
        logits = logits[:, :, -1] if logits is not None else None
        y, stance = batch.y, batch.stance
    else:
        torque = torque[batch.mask]
        logits = logits.transpose(1, 2)[batch.mask] if logits is not None else None
        y, stance = batch.y[batch.mask], batch.stance[batch.mask]
    if batch.push_off_weight > 0.0:
        weighted = (1.0 + batch.push_off_weight * torch.clamp(y, min=0.0)) * (torque - y) ** 2
        losses = [weighted.mean() if reduction == "mean" else weighted.sum()]
    else:
        losses = [F.mse_loss(torque, y, reduction=reduction)]
    if logits is not None:
        losses.append(F.cross_entropy(logits, stance.long(), reduction=reduction))
    return losses


class BatchSource:
    """Shuffled batches of a chunk set, as sequence chunks or as the windows they contain."""

    def __init__(
        self, chunks: Chunks, mode: str, batch_size: int, device: torch.device, push_off_weight: float = 0.0
    ) -> None:
        self.chunks, self.mode, self.batch_size, self.device = chunks, mode, batch_size, device
        self.push_off_weight = push_off_weight
        self._x = torch.from_numpy(chunks.x).to(device)
        self._y = torch.from_numpy(chunks.y_nm_per_kg).to(device)
        self._s = torch.from_numpy(chunks.stance).to(device)
        self._m = torch.from_numpy(chunks.mask).to(device)
        self._win_chunk, self._win_end = chunks.window_index()

    @property
    def n_windows(self) -> int:
        return self.chunks.n_windows

    def __len__(self) -> int:
        n = len(self.chunks) if self.mode == "sequence" else self.n_windows
        return math.ceil(n / self.batch_size)

    def batches(self, rng: np.random.Generator | None) -> list[Batch]:
        n = len(self.chunks) if self.mode == "sequence" else self.n_windows
        order = rng.permutation(n) if rng is not None else np.arange(n)
        return [self._batch(order[i : i + self.batch_size]) for i in range(0, n, self.batch_size)]

    def _batch(self, index: np.ndarray) -> Batch:
        if self.mode == "sequence":
            idx = torch.from_numpy(index).to(self.device)
            return Batch(self._x[idx], self._y[idx], self._s[idx], self._m[idx], self.push_off_weight)
        x, y, s = self.chunks.gather_windows(self._win_chunk[index], self._win_end[index])
        return Batch(self._on_device(x), self._on_device(y), self._on_device(s), None, self.push_off_weight)

    def _on_device(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).to(self.device)


def mean_task_losses(model: TCN, source: BatchSource) -> list[float]:
    """Per-task losses averaged over every window of ``source`` (no gradient, eval mode)."""
    was_training = model.training
    model.eval()
    totals: list[float] | None = None
    with torch.no_grad():
        for batch in source.batches(None):
            n = int(batch.mask.sum()) if batch.mask is not None else len(batch.y)
            losses = [float(loss) * n for loss in task_losses(model, batch)]
            totals = losses if totals is None else [a + b for a, b in zip(totals, losses, strict=True)]
    model.train(was_training)
    assert totals is not None
    return [t / source.n_windows for t in totals]
