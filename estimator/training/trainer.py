"""Training of TCN1OUT / TCN2OUT (docs/reproduction.md): sequence and windowed modes, EMA loss balancing, protocol.

Batches ("32 window-equivalents"). The paper draws batches of 32 windows. In sequence mode a batch
holds ``batch_size`` = 32 chunks instead: each of the paper's 32 slots becomes one randomly drawn
chunk of ``chunk_len`` samples that carries the ``chunk_len - 56`` consecutive windows ending in it,
computed in one forward pass without recomputing the overlap. With ``chunk_len = 57`` this is
exactly the paper's batch; the default 128 gives each slot 72 windows. An epoch visits every window
of the training data once in both modes. Windowed mode draws ``batch_size`` explicit windows.

Losses are means over the windows of a batch: MSE for the moment and cross-entropy for stance. TCN2OUT
combines them with :class:`~estimator.training.losses.EMALossBalancer`; TCN1OUT uses the MSE alone. The checkpoint kept is
the epoch with the lowest validation moment MSE (the quantity both models share).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from estimator.data.augment import AugmentConfig, augment_chunks
from estimator.data.loaded_trials import TARGETS, LoadedTrial, channel_names, size_normalized, targets_of
from estimator.data.windows import Chunks, TrialSequence, make_chunks
from estimator.evaluation.evaluate import evaluate_model
from estimator.evaluation.metrics import torque_metrics
from estimator.runtime import channels
from estimator.runtime.body_size import checked_height_m, size_factor
from estimator.runtime.standardizer import Standardizer
from estimator.training import distributed
from estimator.training.device import resolve_device, seed_everything
from estimator.training.losses import BatchSource, EMALossBalancer, mean_task_losses, task_losses
from estimator.training.tcn import TCN, ResidualBlock, TCNConfig

TRAINING_MODES: tuple[str, ...] = ("sequence", "windowed")
# Inputs the network may use. "sagittal" keeps the 16-channel interface but zeroes the out-of-plane
# channels (roll/yaw angles, x/z gyros) in training and their first-layer weights afterwards.
OUT_OF_PLANE_CHANNELS: tuple[str, ...] = tuple(
    c for c in channels.MODEL_CHANNELS if any(f"_{k}_{a}_" in c for k in ("angle", "gyro") for a in ("x", "z"))
)
# "sagittal_imu" also ignores the encoder, whose meaning differs between sources (the foot-pitch proxy
# in Unimpaired data, an ankle angle from an exo or a gait lab's model).
INPUT_MASKS: dict[str, tuple[str, ...]] = {
    "paper": (),
    "sagittal": OUT_OF_PLANE_CHANNELS,
    "sagittal_imu": (*OUT_OF_PLANE_CHANNELS, channels.ENCODER),
}


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings; the defaults are the paper's protocol."""

    epochs: int = 80
    lr: float = 1e-4
    weight_decay: float = 1e-2
    batch_size: int = 32
    chunk_len: int = 128
    mode: str = "sequence"
    ema_alpha: float = 0.9
    val_fraction: float = 0.1
    seed: int = 0
    device: str = "auto"
    progress: bool = True
    # What the model learns and from which inputs (docs/reproduction.md, "Training for transfer").
    target: str = "net"
    lead_ms: float = 0.0
    inputs: str = "paper"
    augment: AugmentConfig | None = None
    # Validation (early stopping, checkpoint choice) on these participants' trials, which are then
    # not trained on; empty: a random ``val_fraction`` of the chunks (the paper's split).
    val_participants: tuple[str, ...] = ()
    # W of the push-off-weighted torque loss, in training and validation (estimator.training.losses);
    # 0: the paper's MSE.
    push_off_weight: float = 0.0
    # Size-scaled target: the moment of a walker this tall (estimator.runtime.body_size); None: Nm/kg as recorded.
    reference_height_m: float | None = None

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {self.target!r}")
        if not 0.0 <= self.lead_ms <= 200.0:
            raise ValueError(f"lead must be in [0, 200] ms, got {self.lead_ms}")
        period_ms = 1000.0 / channels.SAMPLE_RATE_HZ
        if abs(self.lead_ms / period_ms - round(self.lead_ms / period_ms)) > 1e-6:
            raise ValueError(f"lead must be a whole number of {period_ms:g}-ms samples, got {self.lead_ms} ms")
        if self.inputs not in INPUT_MASKS:
            raise ValueError(f"inputs must be one of {tuple(INPUT_MASKS)}, got {self.inputs!r}")
        if self.mode not in TRAINING_MODES:
            raise ValueError(f"training mode must be one of {TRAINING_MODES}, got {self.mode!r}")
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"epochs and batch size must be >= 1, got {self.epochs} and {self.batch_size}")
        if not 0.0 < self.ema_alpha <= 1.0:
            raise ValueError(f"EMA alpha must be in (0, 1], got {self.ema_alpha}")
        if self.lr <= 0.0:
            raise ValueError(f"learning rate must be positive, got {self.lr}")
        if not 0.0 <= self.push_off_weight <= 100.0:
            raise ValueError(f"push-off weight must be in [0, 100], got {self.push_off_weight}")
        if self.reference_height_m is not None:
            checked_height_m(self.reference_height_m, "reference height")

    @property
    def lead_samples(self) -> int:
        return round(self.lead_ms / 1000.0 * channels.SAMPLE_RATE_HZ)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["augment"] = None if self.augment is None else self.augment.to_dict()
        return d


@dataclass
class TrainResult:
    model: TCN
    best_epoch: int
    best_val_mse: float
    history: list[dict[str, float]] = field(default_factory=list)
    wall_time_s: float = 0.0
    n_train_windows: int = 0


def train(
    model: TCN,
    train_chunks: Chunks,
    val_chunks: Chunks,
    config: TrainConfig,
    desc: str = "train",
    epoch_chunks: Callable[[np.random.Generator], Chunks] | None = None,
) -> TrainResult:
    """AdamW on the training chunks; returns the model at its best validation moment MSE.

    ``epoch_chunks(rng)``, when given, draws each epoch's training chunks afresh (augmentation);
    ``train_chunks`` then only sizes the run.
    """
    rng = seed_everything(config.seed)
    augment_rng = np.random.default_rng([config.seed, 1])
    dp = distributed.active()  # under torchrun: DDP over shards of the same global batches
    device = dp.device if dp is not None else resolve_device(config.device)
    model.to(device).train()
    net = dp.wrap(model) if dp is not None else model
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    balancer = EMALossBalancer(config.ema_alpha) if model.config.has_stance_head else None
    train_src = BatchSource(train_chunks, config.mode, config.batch_size, device, config.push_off_weight)
    val_src = BatchSource(val_chunks, "sequence", config.batch_size, device, config.push_off_weight)
    best_state, best_val, best_epoch = copy.deepcopy(model.state_dict()), math.inf, 0
    history: list[dict[str, float]] = []
    start = time.perf_counter()
    bar = tqdm(
        range(1, config.epochs + 1),
        desc=desc,
        unit="epoch",
        disable=not config.progress or (dp is not None and not dp.is_main),
        leave=False,
    )
    for epoch in bar:
        running, n_batches = 0.0, 0
        if epoch_chunks is not None:
            train_src = BatchSource(
                epoch_chunks(augment_rng), config.mode, config.batch_size, device, config.push_off_weight
            )
        for batch in train_src.batches(rng):
            losses = task_losses(model, batch) if dp is None else dp.task_losses(net, batch)
            loss = balancer(losses) if balancer is not None else losses[0]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            running += float(losses[0].detach())
            n_batches += 1
        val = mean_task_losses(model, val_src) if dp is None else dp.mean_task_losses(model, val_src)
        history.append({"epoch": epoch, "train_mse": running / max(n_batches, 1), "val_mse": val[0]})
        if val[0] < best_val:
            best_val, best_epoch = val[0], epoch
            best_state = copy.deepcopy(model.state_dict())
        bar.set_postfix(train_mse=f"{running / max(n_batches, 1):.4f}", val_mse=f"{val[0]:.4f}", best=best_epoch)
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(model, best_epoch, best_val, history, time.perf_counter() - start, train_src.n_windows)


def predict(model: TCN, x: np.ndarray, device: torch.device | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Causal forward over a whole (T, C) standardized sequence: (torque (T,), p_stance (T,) or NaN)."""
    device = device or next(model.parameters()).device
    model.eval()
    with torch.no_grad():
        torque, logits = model(torch.from_numpy(np.ascontiguousarray(x.T, dtype=np.float32))[None].to(device))
    torque_np = torque[0].cpu().numpy().astype(np.float64)
    if logits is None:
        return torque_np, np.full(len(x), np.nan)
    return torque_np, torch.softmax(logits[0], dim=0)[1].cpu().numpy().astype(np.float64)


def to_sequences(
    trials: Sequence[LoadedTrial],
    standardizer: Any,
    input_set: str = "model",
    target: str = "net",
    lead_samples: int = 0,
) -> list[TrialSequence]:
    """Training sequences; ``standardizer`` None keeps the raw inputs (augmentation standardizes later)."""
    out = []
    for t in trials:
        x = t.inputs(input_set)
        y, stance, valid = targets_of(t.prepared, target, lead_samples)
        out.append(
            TrialSequence(
                (x if standardizer is None else standardizer.transform(x)).astype(np.float32),
                y,
                stance,
                t.participant_id,
                t.trial_id,
                valid=None if valid.all() else valid,
            )
        )
    return out


@dataclass
class FittedModel:
    """A trained model with the standardizer and data it was trained on."""

    model: TCN
    standardizer: Any
    input_set: str
    result: TrainResult
    trained_on: list[tuple[str, str, str]]  # (participant_id, trial_id, file sha256), incl. pretraining
    target: str = "net"
    lead_samples: int = 0
    ignored_channels: tuple[str, ...] = ()
    augment: dict[str, Any] | None = None
    reference_height_m: float | None = None  # size-scaled: the outputs are a walker of this height's moment


def standardize_chunks(chunks: Chunks, standardizer: Any, ignored: Sequence[int] = ()) -> Chunks:
    """Raw-input chunks z-scored per channel; ``ignored`` channels become 0 (the network never sees them)."""
    x = ((chunks.x - standardizer.mean[None, :, None]) / standardizer.std[None, :, None]).astype(np.float32)
    if len(ignored):
        x[:, list(ignored), :] = 0.0
    return Chunks(x, chunks.y_nm_per_kg, chunks.stance, chunks.mask, chunks.receptive_field)


def zero_input_weights(model: TCN, ignored: Sequence[int]) -> None:
    """Cut the ignored inputs from the network: their first-block convolution and residual weights."""
    if not len(ignored):
        return
    block = model.blocks[0]
    assert isinstance(block, ResidualBlock)  # a TCN's blocks are ResidualBlocks; narrows the Module
    with torch.no_grad():
        block.conv1.weight[:, list(ignored), :] = 0.0
        if block.downsample is not None:
            block.downsample.weight[:, list(ignored), :] = 0.0


def fit(
    tcn_config: TCNConfig,
    trials: Sequence[LoadedTrial],
    config: TrainConfig,
    *,
    input_set: str = "model",
    init: FittedModel | None = None,
    desc: str = "train",
) -> FittedModel:
    """Train on ``trials`` with a random chunk-level train/validation split, or, with
    ``config.val_participants``, validate on those participants' trials and train on the others.

    From scratch the standardizer is fit on ``trials``. With ``init`` (fine-tuning) all weights start
    from the pretrained model and its standardizer is kept, so the inputs mean what they meant
    during pretraining; both use training data only. ``config`` sets the target, the lead, the
    ignored inputs and the augmentation, which is redrawn every epoch on the raw training chunks;
    validation chunks are never augmented.
    """

    if not trials:
        raise ValueError("no training trials")
    names = channel_names(input_set)
    ignored = [names.index(c) for c in INPUT_MASKS[config.inputs] if c in names]
    held = set(config.val_participants)
    val_trials = [t for t in trials if t.participant_id in held]
    if held and not val_trials:
        raise ValueError(f"validation participant(s) {', '.join(sorted(held))} have no trials here")
    if held:
        trials = [t for t in trials if t.participant_id not in held]
        if not trials:
            raise ValueError("every trial belongs to a validation participant: nothing left to train on")
    if init is not None and init.reference_height_m != config.reference_height_m:
        raise ValueError(
            f"fine-tuning a model of reference height {init.reference_height_m} with reference {config.reference_height_m}: "
            "its outputs would change meaning"
        )
    trials = size_normalized(trials, config.reference_height_m)
    val_trials = size_normalized(val_trials, config.reference_height_m)
    standardizer = init.standardizer if init is not None else Standardizer.fit([t.inputs(input_set) for t in trials])

    def raw_chunks(subset: Sequence[LoadedTrial]) -> Chunks:
        sequences = to_sequences(subset, None, input_set, config.target, config.lead_samples)
        return make_chunks(sequences, config.chunk_len, tcn_config.receptive_field)

    if held:
        train_raw, val_raw = raw_chunks(trials), raw_chunks(val_trials)
    else:
        train_raw, val_raw = raw_chunks(trials).split(config.val_fraction, np.random.default_rng(config.seed))
    epoch_chunks: Callable[[np.random.Generator], Chunks] | None = None
    if config.augment is not None:
        augment = config.augment

        def augmented(rng: np.random.Generator) -> Chunks:
            return standardize_chunks(augment_chunks(train_raw, names, augment, rng), standardizer, ignored)

        epoch_chunks = augmented
    seed_everything(config.seed)
    model = TCN(tcn_config)
    if init is not None:
        model.load_state_dict(init.model.state_dict())
    result = train(
        model,
        standardize_chunks(train_raw, standardizer, ignored),
        standardize_chunks(val_raw, standardizer, ignored),
        config,
        desc=desc,
        epoch_chunks=epoch_chunks,
    )
    zero_input_weights(result.model, ignored)
    provenance = [(t.participant_id, t.trial_id, t.file_sha256) for t in trials]
    if init is not None:
        provenance = init.trained_on + provenance
    return FittedModel(
        result.model.cpu(),
        standardizer,
        input_set,
        result,
        provenance,
        target=config.target,
        lead_samples=config.lead_samples,
        ignored_channels=tuple(names[i] for i in ignored),
        augment=None if config.augment is None else config.augment.to_dict(),
        reference_height_m=config.reference_height_m,
    )


@dataclass(frozen=True)
class TrialOutput:
    """One trial's whole causal output and the truth at the same time (no lead): what the exo delivers."""

    estimate_nm_per_kg: np.ndarray
    truth_now_nm_per_kg: np.ndarray
    valid_now: np.ndarray
    stance: np.ndarray
    start: int  # the first sample whose receptive field lies inside the trial


@dataclass
class Predictions:
    """A model's causal outputs on trials, with the truth it is scored against (scored samples only)."""

    truth_nm_per_kg: np.ndarray
    estimate_nm_per_kg: np.ndarray
    stance: np.ndarray
    p_stance: np.ndarray
    valid: np.ndarray
    per_trial: list[TrialOutput] = field(default_factory=list)


def predict_trials(fitted: FittedModel, trials: Sequence[LoadedTrial], transform: Any = None) -> Predictions:
    """Run the causal model over whole trials; score outputs whose receptive field lies inside the trial.

    ``transform(x_raw) -> x_raw`` optionally alters the raw inputs first (feature importance).
    """
    rf = fitted.model.receptive_field
    parts: list[tuple[np.ndarray, ...]] = []
    per_trial: list[TrialOutput] = []
    for t in trials:
        x_raw = t.inputs(fitted.input_set)
        if transform is not None:
            x_raw = transform(x_raw)
        if len(x_raw) < rf:
            continue
        torque, p_stance = predict(fitted.model, fitted.standardizer.transform(x_raw).astype(np.float32))
        if fitted.reference_height_m is not None:  # the participant's moment, as the engine gives it
            torque = torque * size_factor(t.height_m, fitted.reference_height_m)
        y, stance, valid = targets_of(t.prepared, fitted.target, fitted.lead_samples)
        parts.append((y[rf - 1 :], torque[rf - 1 :], stance[rf - 1 :], p_stance[rf - 1 :], valid[rf - 1 :]))
        now, _, valid_now = targets_of(t.prepared, fitted.target, 0)
        per_trial.append(TrialOutput(torque, now, valid_now, stance, rf - 1))
    if not parts:
        raise ValueError("no evaluation trial is as long as the receptive field")
    y, e, s, p, v = (np.concatenate(a) for a in zip(*parts, strict=True))
    return Predictions(y, e, s, p, v, per_trial)


def evaluate(
    fitted: FittedModel,
    trials: Sequence[LoadedTrial],
    transform: Any = None,
) -> dict[str, float]:
    """Metrics pooled over the valid outputs of ``trials`` whose receptive field lies inside the trial.

    The truth is the model's own target (its moment kind, ``lead`` ahead). ``transform(x_raw) ->
    x_raw`` optionally alters the raw inputs first (feature importance).
    """

    pr = predict_trials(fitted, trials, transform)
    if not pr.valid.any():
        raise ValueError("no valid ground truth (gt_valid) in the evaluation trials")
    p = None if np.isnan(pr.p_stance).all() else pr.p_stance
    return torque_metrics(pr.truth_nm_per_kg, pr.estimate_nm_per_kg, pr.stance, p, valid=pr.valid)


def evaluate_artifact(artifact: Any, data_dir: str | Path, cohorts: Sequence[str] | None = None) -> dict[str, Any]:
    """A model file run through the numpy streaming engine (reset per trial) beside the zero and
    phase-template baselines, on valid samples: see :func:`estimator.evaluation.evaluate.evaluate_model`."""

    return evaluate_model(artifact, data_dir, cohorts)
