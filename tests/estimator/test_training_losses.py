"""Sequence training computes the paper's windowed loss; EMA balancing; the training loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from estimator.data.windows import TrialSequence, make_chunks
from estimator.training.device import resolve_device
from estimator.training.losses import BatchSource, EMALossBalancer, mean_task_losses, task_losses
from estimator.training.tcn import TCN, TCNConfig
from estimator.training.trainer import TrainConfig, train


def _sequences(lengths: tuple[int, ...], n_in: int = 16, seed: int = 0) -> list[TrialSequence]:
    rng = np.random.default_rng(seed)
    out = []
    for n in lengths:
        x = rng.normal(size=(n, n_in)).astype(np.float32)
        y = (np.convolve(x[:, 0], np.ones(9) / 9, mode="same") + 0.1 * rng.normal(size=n)).astype(np.float32)
        out.append(TrialSequence(x, y, (x[:, 1] > 0).astype(np.float32)))
    return out


@pytest.mark.parametrize("kind", ["tcn2out", "tcn1out"])
def test_sequence_and_windowed_losses_are_equal(kind: str) -> None:
    torch.manual_seed(0)
    model = TCN(TCNConfig(kind=kind))
    chunks = make_chunks(_sequences((300, 130, 57)), chunk_len=128, receptive_field=57)
    device = torch.device("cpu")
    seq = mean_task_losses(model, BatchSource(chunks, "sequence", 32, device))
    win = mean_task_losses(model, BatchSource(chunks, "windowed", 32, device))
    assert len(seq) == len(win) == (2 if kind == "tcn2out" else 1)
    np.testing.assert_allclose(seq, win, rtol=1e-5, atol=1e-7)


def test_one_sequence_batch_equals_the_batch_of_its_windows() -> None:
    torch.manual_seed(1)
    model = TCN(TCNConfig(kind="tcn2out"))
    chunks = make_chunks(_sequences((300,), seed=2), chunk_len=100, receptive_field=57)
    seq_batch = BatchSource(chunks, "sequence", len(chunks), torch.device("cpu")).batches(None)[0]
    win_batch = BatchSource(chunks, "windowed", chunks.n_windows, torch.device("cpu")).batches(None)[0]
    for a, b in zip(task_losses(model, seq_batch), task_losses(model, win_batch), strict=True):
        assert float(a.detach()) == pytest.approx(float(b.detach()), rel=1e-5)


def test_the_push_off_weight_counts_each_error_by_the_moment_it_should_be() -> None:
    torch.manual_seed(2)
    model = TCN(TCNConfig(kind="tcn2out"))
    chunks = make_chunks(_sequences((300, 130), seed=3), chunk_len=128, receptive_field=57)
    cpu = torch.device("cpu")
    batch = BatchSource(chunks, "sequence", len(chunks), cpu, push_off_weight=3.0).batches(None)[0]
    assert batch.mask is not None
    with torch.no_grad():
        torque = model(batch.x)[0][batch.mask].numpy()
        weighted, stance = task_losses(model, batch)
        plain = task_losses(model, BatchSource(chunks, "sequence", len(chunks), cpu).batches(None)[0])
    y = batch.y[batch.mask].numpy()
    assert (y > 0).any() and (y < 0).any()
    by_hand = np.mean((1.0 + 3.0 * np.maximum(y, 0.0)) * (torque - y) ** 2)
    assert float(weighted) == pytest.approx(by_hand, rel=1e-5)
    assert float(plain[0]) == pytest.approx(np.mean((torque - y) ** 2), rel=1e-5)
    assert float(stance) == pytest.approx(float(plain[1]))  # the stance loss is not weighted
    # Weighted as the paper's windows would be: sequence and windowed batches agree.
    seq = mean_task_losses(model, BatchSource(chunks, "sequence", 32, cpu, push_off_weight=3.0))
    win = mean_task_losses(model, BatchSource(chunks, "windowed", 32, cpu, push_off_weight=3.0))
    np.testing.assert_allclose(seq, win, rtol=1e-5, atol=1e-7)


def test_ema_balancing_matches_hand_computation() -> None:
    balancer = EMALossBalancer(alpha=0.9)
    l1, l2 = torch.tensor(2.0, requires_grad=True), torch.tensor(0.5, requires_grad=True)
    first = balancer([l1, l2])  # EMA initialised from the first batch: 2/2 + 0.5/0.5
    assert float(first.detach()) == pytest.approx(2.0)
    m1, m2 = torch.tensor(1.0, requires_grad=True), torch.tensor(1.0, requires_grad=True)
    second = balancer([m1, m2])  # EMA = 0.9·1 + 0.1·2 = 1.1 and 0.9·1 + 0.1·0.5 = 0.95
    assert float(second.detach()) == pytest.approx(1.0 / 1.1 + 1.0 / 0.95)
    second.backward()
    # The EMA is detached: d loss / d L_k = 1 / EMA_k, no gradient through the EMA.
    assert m1.grad is not None and m2.grad is not None and balancer.ema is not None
    assert float(m1.grad) == pytest.approx(1.0 / 1.1)
    assert float(m2.grad) == pytest.approx(1.0 / 0.95)
    assert [float(e) for e in balancer.ema] == pytest.approx([1.1, 0.95])


def test_training_reduces_loss_and_keeps_best_checkpoint() -> None:
    chunks = make_chunks(_sequences((900, 900), n_in=4, seed=3), chunk_len=128, receptive_field=57)
    train_chunks, val_chunks = chunks.split(0.2, np.random.default_rng(0))
    torch.manual_seed(0)
    model = TCN(TCNConfig(kind="tcn2out", n_inputs=4, n_channels=16))
    before = mean_task_losses(model, BatchSource(val_chunks, "sequence", 32, torch.device("cpu")))[0]
    result = train(model, train_chunks, val_chunks, TrainConfig(epochs=8, lr=3e-3, progress=False))
    after = mean_task_losses(result.model, BatchSource(val_chunks, "sequence", 32, torch.device("cpu")))[0]
    assert after < 0.7 * before
    assert after == pytest.approx(result.best_val_mse, rel=1e-5)
    assert result.best_val_mse == min(h["val_mse"] for h in result.history)
    assert len(result.history) == 8 and result.n_train_windows == train_chunks.n_windows


def test_training_is_seeded() -> None:
    chunks = make_chunks(_sequences((600,), n_in=4, seed=4), chunk_len=100, receptive_field=57)
    tr, va = chunks.split(0.2, np.random.default_rng(0))
    runs = []
    for _ in range(2):
        torch.manual_seed(0)
        model = TCN(TCNConfig(kind="tcn1out", n_inputs=4, n_channels=8))
        runs.append(train(model, tr, va, TrainConfig(epochs=2, progress=False, seed=5)).history)
    assert runs[0] == runs[1]


def test_bad_training_settings_are_rejected() -> None:
    with pytest.raises(ValueError, match="training mode"):
        TrainConfig(mode="online")
    with pytest.raises(ValueError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(ValueError, match="push-off weight"):
        TrainConfig(push_off_weight=-1.0)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")
    assert resolve_device("auto").type in ("cpu", "cuda")
