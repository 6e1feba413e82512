"""Training-data augmentation for transfer from the simulator to real walking.

Every transform works on chunks of *raw* inputs (physical units, post-stroke sensor frames, before
standardization) and is redrawn for every chunk in every epoch:

- ``rotation``: a random sensor-mounting rotation ``Q`` per segment (up to ``rotation_deg``) and one
  random heading ``H`` about the vertical per chunk (up to ``heading_deg``). The orientation becomes
  ``R' = H · R · Q`` (scipy rotation composition, read back as the trial format's Euler angles) and
  the body-frame gyro ``ω' = Qᵀ ω`` (a heading change leaves body rates unchanged), so angles and
  gyros stay mutually consistent.
- ``mirror``: with probability 1/2 per segment, the out-of-plane motion changes sign: roll and yaw
  angles and the x and z gyros are negated (a reflection through the sagittal plane). Real
  out-of-plane waves differ from the simulator's (real thigh roll runs opposite in phase), and this
  keeps the model from relying on their sign.
- ``noise``: white noise on angles and gyros. ``bias``: a constant gyro offset per segment and axis.
- ``encoder``: the ankle encoder as a real one reads it: an unknown zero (a constant offset per chunk,
  N(0, ``encoder_offset_deg``)) and a small lag behind the IMUs (0 to ``encoder_lag_samples``
  whole samples, the first value held). A gait lab's ankle angle and an exo's encoder differ from
  the simulator's and from each other by exactly these.
- ``warp``: a smooth time warp with fixed ends, ``s(τ) = τ + a·(L−1)/(2π)·(sin(2πτ/(L−1) + φ) − sin φ)``
  (local walking speed 1 ± a); angles and targets are resampled at ``s(τ)``, gyros are also scaled
  by ``ds/dτ`` because angular rates scale with speed.
- ``tempo``: half the chunks are read at one slower rate ``k`` drawn in [``tempo_min``, 1] from a
  random start, ``s(τ) = τ₀ + k·τ`` (after the warp where both run): the same walking at ``k`` times
  its cadence, every stride ``1/k`` as long, gyros scaled by ``k``. The real walkers of the archive
  are mostly children with short strides; adults, and people after a stroke, walk with longer ones.

The moment target is left as it is apart from the warp: a mounting error changes what the sensors
read, not what the ankle does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.data.windows import Chunks
from estimator.runtime import channels

AUGMENTATIONS: tuple[str, ...] = ("rotation", "mirror", "noise", "bias", "warp", "tempo", "encoder")
# What ``--augment default`` switches on. Mirroring is measured separately (docs/reproduction.md).
DEFAULT_AUGMENTATIONS: tuple[str, ...] = ("rotation", "noise", "bias", "warp", "encoder")
OUT_OF_PLANE_AXES: tuple[str, ...] = ("x", "z")


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations run and how strong they are (physical units)."""

    enabled: tuple[str, ...] = DEFAULT_AUGMENTATIONS
    rotation_deg: float = 15.0
    heading_deg: float = 10.0
    angle_noise_deg: float = 0.5
    gyro_noise_dps: float = 3.0
    gyro_bias_dps: float = 3.0
    warp_amplitude: float = 0.1
    tempo_min: float = 0.7
    encoder_offset_deg: float = 5.0
    encoder_lag_samples: int = 3

    def __post_init__(self) -> None:
        unknown = [a for a in self.enabled if a not in AUGMENTATIONS]
        if unknown:
            raise ValueError(
                f"unknown augmentation(s) {', '.join(unknown)}; expected some of {', '.join(AUGMENTATIONS)}"
            )
        for name in (
            "rotation_deg",
            "heading_deg",
            "angle_noise_deg",
            "gyro_noise_dps",
            "gyro_bias_dps",
            "encoder_offset_deg",
            "encoder_lag_samples",
        ):
            if getattr(self, name) < 0.0:
                raise ValueError(f"augmentation {name} must be >= 0, got {getattr(self, name)}")
        if self.rotation_deg > 90.0 or self.heading_deg > 90.0:
            raise ValueError(
                f"augmentation rotations must be <= 90 deg, got {self.rotation_deg} and {self.heading_deg}"
            )
        if self.encoder_lag_samples > 20:
            raise ValueError(f"encoder lag must be at most 20 samples, got {self.encoder_lag_samples}")
        if not 0.0 <= self.warp_amplitude < 0.5:
            raise ValueError(f"time-warp amplitude must be in [0, 0.5), got {self.warp_amplitude}")
        if not 0.0 < self.tempo_min <= 1.0:
            raise ValueError(f"slowest tempo must be in (0, 1], got {self.tempo_min}")

    @classmethod
    def from_names(cls, spec: str, **strengths: Any) -> AugmentConfig | None:
        """``none`` → None; ``default``; ``all``; or a comma list such as ``rotation,warp``."""
        spec = spec.strip().lower()
        if spec == "none":
            return None
        names = {"default": DEFAULT_AUGMENTATIONS, "all": AUGMENTATIONS}.get(spec)
        if names is None:
            names = tuple(n.strip() for n in spec.split(",") if n.strip())
            if not names:
                raise ValueError("--augment needs none, default, all or a comma list of " + ", ".join(AUGMENTATIONS))
        return cls(enabled=tuple(names), **strengths)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["enabled"] = list(self.enabled)
        return d


@dataclass(frozen=True)
class _Segment:
    """Column indices of one segment's channels in a channel list (None where absent)."""

    angle: list[int] | None
    gyro: list[int] | None
    acc: list[int] | None


def _segments(names: Sequence[str]) -> list[_Segment]:
    index = {n: i for i, n in enumerate(names)}

    def cols(seg: str, kind: str) -> list[int] | None:
        found = [index.get(channels.imu_column(seg, kind, ax)) for ax in channels.AXES]
        present = [i for i in found if i is not None]
        if not present:
            return None
        if len(present) < len(found):
            raise ValueError(f"augmentation needs all three {seg} {kind} axes or none, channel list has {found}")
        return present

    out = [_Segment(cols(s, "angle"), cols(s, "gyro"), cols(s, "acc")) for s in channels.SEGMENTS]
    return [s for s in out if s.angle or s.gyro or s.acc]


def _random_rotvecs(n: int, max_deg: float, rng: np.random.Generator) -> np.ndarray:
    """n rotation vectors (rad) about uniformly random axes by angles uniform in [0, max_deg]."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * np.deg2rad(rng.uniform(0.0, max_deg, size=(n, 1)))


def rotate_segment(
    angles_deg: np.ndarray | None,
    gyro_dps: np.ndarray | None,
    mounting: Rotation,
    heading_deg: np.ndarray | float = 0.0,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """One segment's (M, 3) Euler angles and gyros seen by a sensor mounted rotated by ``mounting``.

    Orientation ``R' = Rz(heading) · R · Q``; body-frame gyro ``ω' = Qᵀ ω``. ``mounting`` and
    ``heading_deg`` are one value or one per row.
    """
    angles_new = None
    if angles_deg is not None:
        r = Rotation.from_euler("xyz", angles_deg, degrees=True)
        heading = Rotation.from_euler("z", np.broadcast_to(heading_deg, (len(angles_deg),))[:, None], degrees=True)
        angles_new = (heading * r * mounting).as_euler("xyz", degrees=True)
    gyro_new = None if gyro_dps is None else mounting.inv().apply(gyro_dps)
    return angles_new, gyro_new


def _warp(n: int, length: int, amplitude: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Source times s (n, L) and rates ds/dτ (n, L) of smooth warps with s(0) = 0 and s(L−1) = L−1."""
    tau = np.arange(length, dtype=np.float64)
    a = rng.uniform(-amplitude, amplitude, size=(n, 1))
    phi = rng.uniform(0.0, 2.0 * np.pi, size=(n, 1))
    w = 2.0 * np.pi / (length - 1)
    s = tau + a / w * (np.sin(w * tau + phi) - np.sin(phi))
    return np.clip(s, 0.0, length - 1.0), 1.0 + a * np.cos(w * tau + phi)


def _time_map(
    n: int, length: int, config: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray] | None:
    """Source times s (n, L) and rates ds/dτ (n, L) of the warp and tempo augmentations; None where neither runs."""
    on = set(config.enabled)
    warp = "warp" in on and config.warp_amplitude > 0.0
    tempo = "tempo" in on and config.tempo_min < 1.0
    if not (warp or tempo):
        return None
    if warp:
        s, rate = _warp(n, length, config.warp_amplitude, rng)
    else:
        s, rate = np.tile(np.arange(length, dtype=np.float64), (n, 1)), np.ones((n, length))
    if tempo:
        k = np.where(rng.random((n, 1)) < 0.5, rng.uniform(config.tempo_min, 1.0, size=(n, 1)), 1.0)
        start = rng.uniform(0.0, 1.0, size=(n, 1)) * (1.0 - k) * (length - 1)
        s, rate = start + k * s, k * rate
    return s, rate


def _resample(values: np.ndarray, s: np.ndarray) -> np.ndarray:
    """values (N, C, L) or (N, L) read at fractional times s (N, L) by linear interpolation."""
    lo = np.floor(s).astype(np.int64)
    hi = np.minimum(lo + 1, s.shape[1] - 1)
    frac = (s - lo).astype(values.dtype)
    if values.ndim == 3:

        def take(i: np.ndarray) -> np.ndarray:
            return np.take_along_axis(values, i[:, None, :].repeat(values.shape[1], 1), axis=2)

        return take(lo) * (1 - frac[:, None, :]) + take(hi) * frac[:, None, :]
    return np.take_along_axis(values, lo, 1) * (1 - frac) + np.take_along_axis(values, hi, 1) * frac


def _rows(x: np.ndarray, cols: list[int] | None) -> np.ndarray | None:
    """The three channels ``cols`` of x (N, 3+, L) as (N·L, 3) rows; None for a segment without them."""
    return None if not cols else x[:, cols, :].transpose(0, 2, 1).reshape(-1, 3)


def encoder_as_measured(encoder_deg: np.ndarray, config: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """(N, L) encoder rows with one random zero offset and one random whole-sample lag per row."""
    n, length = encoder_deg.shape
    offset = rng.normal(0.0, config.encoder_offset_deg, size=(n, 1))
    lag = np.asarray(rng.integers(0, config.encoder_lag_samples + 1, size=n)).reshape(n, 1)
    source = np.clip(np.arange(length)[None, :] - lag, 0, length - 1)
    return np.take_along_axis(encoder_deg, source, axis=1) + offset


def augment_chunks(chunks: Chunks, names: Sequence[str], config: AugmentConfig, rng: np.random.Generator) -> Chunks:
    """A freshly augmented copy of raw-input ``chunks`` whose channels are ``names``."""
    if chunks.x.shape[1] != len(names):
        raise ValueError(f"chunks have {chunks.x.shape[1]} channels, the channel list {len(names)}")
    x = chunks.x.astype(np.float64, copy=True)
    y, stance, mask = chunks.y_nm_per_kg, chunks.stance, chunks.mask
    n, _, length = x.shape
    on = set(config.enabled)
    segments = _segments(names)
    angle_cols = [c for seg in segments if seg.angle for c in seg.angle]
    if angle_cols:  # continuous angles, so that resampling never interpolates across ±180°
        x[:, angle_cols, :] = np.unwrap(x[:, angle_cols, :], period=360.0, axis=2)
    time_map = _time_map(n, length, config, rng)
    if time_map is not None:
        s, rate = time_map
        x = _resample(x, s)
        for seg in segments:
            if seg.gyro:
                x[:, seg.gyro, :] *= rate[:, None, :]
        y = _resample(y.astype(np.float64), s).astype(np.float32)
        stance = np.take_along_axis(stance, np.rint(s).astype(np.int64), 1)
        lo = np.floor(s).astype(np.int64)
        hi = np.minimum(lo + 1, length - 1)
        keep = np.take_along_axis(mask, lo, 1) & np.take_along_axis(mask, hi, 1)
        mask = keep & (np.arange(length) >= chunks.receptive_field - 1)[None, :]
    if "rotation" in on:
        heading = np.repeat(rng.uniform(-config.heading_deg, config.heading_deg, size=n), length)
        for seg in segments:
            q = Rotation.from_rotvec(np.repeat(_random_rotvecs(n, config.rotation_deg, rng), length, axis=0))
            angles, gyro = rotate_segment(_rows(x, seg.angle), _rows(x, seg.gyro), q, heading)
            acc = _rows(x, seg.acc)
            for cols, new in (
                (seg.angle, angles),
                (seg.gyro, gyro),
                (seg.acc, None if acc is None else q.inv().apply(acc)),
            ):
                if cols and new is not None:
                    x[:, cols, :] = new.reshape(n, length, 3).transpose(0, 2, 1)
    if "mirror" in on:
        # Reflection through the sagittal plane: roll and yaw (angles and rates) and lateral acceleration flip.
        for seg in segments:
            flip = np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
            flipped = [
                c[i] for c, axes in ((seg.angle, (0, 2)), (seg.gyro, (0, 2)), (seg.acc, (1,))) if c for i in axes
            ]
            x[:, flipped, :] *= flip[:, None, :]
    if "noise" in on:
        for seg in segments:
            if seg.angle:
                x[:, seg.angle, :] += rng.normal(0.0, config.angle_noise_deg, size=(n, 3, length))
            if seg.gyro:
                x[:, seg.gyro, :] += rng.normal(0.0, config.gyro_noise_dps, size=(n, 3, length))
    if "bias" in on:
        for seg in segments:
            if seg.gyro:
                x[:, seg.gyro, :] += rng.normal(0.0, config.gyro_bias_dps, size=(n, 3, 1))
    if "encoder" in on and channels.ENCODER in names:
        x[:, list(names).index(channels.ENCODER), :] = encoder_as_measured(
            x[:, list(names).index(channels.ENCODER), :], config, rng
        )
    if angle_cols:
        x[:, angle_cols, :] = (x[:, angle_cols, :] + 180.0) % 360.0 - 180.0
    return Chunks(
        x.astype(np.float32), np.asarray(y, np.float32), np.asarray(stance, np.float32), mask, chunks.receptive_field
    )
