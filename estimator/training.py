"""Training of TCN1OUT / TCN2OUT (docs/reproduction.md): sequence and windowed modes, EMA loss balancing, protocol.

Batches ("32 window-equivalents"). The paper draws batches of 32 windows. In sequence mode a batch
holds ``batch_size`` = 32 chunks instead: each of the paper's 32 slots becomes one randomly drawn
chunk of ``chunk_len`` samples that carries the ``chunk_len - 56`` consecutive windows ending in it,
computed in one forward pass without recomputing the overlap. With ``chunk_len = 57`` this is
exactly the paper's batch; the default 128 gives each slot 72 windows. An epoch visits every window
of the training data once in both modes. Windowed mode draws ``batch_size`` explicit windows.

Losses are means over the windows of a batch: MSE for the moment and cross-entropy for stance. TCN2OUT
combines them with :class:`EMALossBalancer`; TCN1OUT uses the MSE alone. The checkpoint kept is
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
from torch.nn import functional as F
from tqdm.auto import tqdm

from estimator import channels, distributed
from estimator.augment import AugmentConfig, augment_chunks
from estimator.tcn import TCN, ResidualBlock, TCNConfig
from estimator.windows import Chunks, TrialSequence, make_chunks

TRAINING_MODES: tuple[str, ...] = ("sequence", "windowed")
# net: the inverse-dynamics ankle moment (the paper's target); biological: net − assist / body mass.
TARGETS: tuple[str, ...] = ("net", "biological")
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

    @property
    def lead_samples(self) -> int:
        return round(self.lead_ms / 1000.0 * channels.SAMPLE_RATE_HZ)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["augment"] = None if self.augment is None else self.augment.to_dict()
        return d


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when available; an unavailable CUDA request is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} requested but CUDA is not available on this machine")
    try:
        return torch.device(name)
    except RuntimeError as exc:
        raise ValueError(f"unknown device {name!r}: {exc}") from exc


def seed_everything(seed: int) -> np.random.Generator:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    return np.random.default_rng(seed)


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
    losses = [F.mse_loss(torque, y, reduction=reduction)]
    if logits is not None:
        losses.append(F.cross_entropy(logits, stance.long(), reduction=reduction))
    return losses


class BatchSource:
    """Shuffled batches of a chunk set, as sequence chunks or as the windows they contain."""

    def __init__(self, chunks: Chunks, mode: str, batch_size: int, device: torch.device) -> None:
        self.chunks, self.mode, self.batch_size, self.device = chunks, mode, batch_size, device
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
            return Batch(self._x[idx], self._y[idx], self._s[idx], self._m[idx])
        x, y, s = self.chunks.gather_windows(self._win_chunk[index], self._win_end[index])
        return Batch(self._on_device(x), self._on_device(y), self._on_device(s), None)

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
    train_src = BatchSource(train_chunks, config.mode, config.batch_size, device)
    val_src = BatchSource(val_chunks, "sequence", config.batch_size, device)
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
            train_src = BatchSource(epoch_chunks(augment_rng), config.mode, config.batch_size, device)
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


def state_to_numpy(model: TCN) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}


def model_from_weights(config: TCNConfig, weights: dict[str, np.ndarray]) -> TCN:
    model = TCN(config)
    model.load_state_dict({k: torch.from_numpy(np.asarray(v)) for k, v in weights.items()})
    return model.eval()


# --- Protocol: data loading, pretraining, fine-tuning, evaluation ------------------------------

INPUT_SETS: tuple[str, ...] = ("model", "imu27")


@dataclass(frozen=True)
class LoadedTrial:
    """A prepared trial with the provenance the artifact fingerprint needs."""

    prepared: Any  # estimator.preprocess.PreparedTrial
    cohort: str
    file_sha256: str
    speed_mps: float = math.nan  # median treadmill speed (the normative baseline's fallback)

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
    from estimator.dataset import PARTICIPANTS_FILE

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
    from estimator.artifact import file_sha256
    from estimator.dataset import Dataset, Participant
    from estimator.preprocess import prepare_trial
    from estimator.trial import read_trial, trial_id_of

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
        out.append(LoadedTrial(prepared, p.cohort, file_sha256(path), speed_mps))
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
    from estimator.preprocess import Standardizer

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
    from estimator.metrics import torque_metrics

    pr = predict_trials(fitted, trials, transform)
    if not pr.valid.any():
        raise ValueError("no valid ground truth (gt_valid) in the evaluation trials")
    p = None if np.isnan(pr.p_stance).all() else pr.p_stance
    return torque_metrics(pr.truth_nm_per_kg, pr.estimate_nm_per_kg, pr.stance, p, valid=pr.valid)


def to_artifact(
    fitted: FittedModel,
    metrics: dict[str, Any],
    provenance: dict[str, Any],
    template_trials: Sequence[LoadedTrial] | None = None,
) -> Any:
    """The torch-free artifact of a fitted model, with per-trial fingerprints of its
    training data and, given ``template_trials`` (the trials it was last trained on), the
    phase-template baseline of their targets and the run-time confidence statistics of their inputs."""
    from estimator import channels
    from estimator.artifact import ModelArtifact, data_fingerprint, training_trial_entries
    from estimator.confidence import fit_confidence
    from estimator.evaluation import fit_phase_template

    names = channel_names(fitted.input_set)
    hp = fitted.model.config.to_dict()
    artifact = ModelArtifact(
        kind=fitted.model.config.kind,
        hyperparameters=hp,
        channels=tuple(names),
        standardizer=fitted.standardizer,
        weights=state_to_numpy(fitted.model),
        fingerprint=data_fingerprint(fitted.trained_on),
        metrics=metrics,
        provenance={
            "best_epoch": fitted.result.best_epoch,
            "best_val_mse": fitted.result.best_val_mse,
            "train_windows": fitted.result.n_train_windows,
            "train_wall_time_s": round(fitted.result.wall_time_s, 1),
            "participants": sorted({p for p, _, _ in fitted.trained_on}),
            "target": fitted.target,
            "lead_ms": fitted.lead_samples * 1000.0 / channels.SAMPLE_RATE_HZ,
            "ignored_channels": list(fitted.ignored_channels),
            "augment": fitted.augment,
            **provenance,
        },
        training_trials=training_trial_entries(fitted.trained_on),
        baselines={}
        if template_trials is None
        else {"phase_template": fit_phase_template(template_trials, fitted.target, fitted.lead_samples).to_dict()},
    )
    if template_trials:
        source = f"{len(template_trials)} training trials of {', '.join(participants_of(template_trials))}"
        artifact.confidence = fit_confidence(
            artifact, [t.inputs(fitted.input_set) for t in template_trials], source=source
        ).to_dict()
    return artifact


def evaluate_artifact(artifact: Any, data_dir: str | Path, cohorts: Sequence[str] | None = None) -> dict[str, Any]:
    """A model file run through the numpy streaming engine (reset per trial) beside the zero and
    phase-template baselines, on valid samples: see :func:`estimator.evaluation.evaluate_model`."""
    from estimator.evaluation import evaluate_model

    return evaluate_model(artifact, data_dir, cohorts)
