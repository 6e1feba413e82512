"""Joint angle and ankle moment curves of one participant, stride by stride.

Each stride starts from the normative curves of Schwartz et al. (2008) interpolated to the stride's
speed (its moment scaled to the participant's height: estimator.runtime.body_size), adds the participant's personal deviation (a smooth periodic curve in units of the normative
SD) and phenotype (post-stroke changes), then a stride-specific realization: stance fraction, time
warp, plantarflexor amplitude and timing, angle deviations and a moment shape perturbation that is
only partly reflected in the kinematics.

Phases: ``phase`` is the stride's own phase (0 = initial contact, toe-off at ``stance_fraction``);
``u`` is the normative phase, where toe-off sits at the normative toe-off of that speed. A smooth
periodic warp ``u = phase + a (1 - cos 2π phase)`` maps one onto the other.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.interpolate import CubicSpline

from estimator.data.normative import STANDARD_GRAVITY_MPS2, load_normative, speed_category_weights
from estimator.runtime.body_size import size_factor
from hardware.sim.participant import (
    CURVE_QUANTITIES,
    PERSONAL_HARMONICS,
    ParticipantProfile,
)

ANGLE_QUANTITIES: tuple[str, ...] = CURVE_QUANTITIES[:4]
MOMENT_INDEX = CURVE_QUANTITIES.index("ankle_plantarflexor_moment")
ANKLE_INDEX = CURVE_QUANTITIES.index("ankle_dorsiflexion")
KNEE_INDEX = CURVE_QUANTITIES.index("knee_flexion")
HIP_INDEX = CURVE_QUANTITIES.index("hip_flexion")
PELVIS_INDEX = CURVE_QUANTITIES.index("pelvis_tilt")

PHASE_GRID_POINTS = 2048
# The moment falling below this (Nm/kg) after its plantarflexor peak marks the normative toe-off.
TOE_OFF_MOMENT_NM_PER_KG = 0.03
# A stride with a 100 % stronger push-off plantarflexes the ankle this much more (deg) around toe-off
# and flexes the knee this much more in early swing (a faster shank swing).
PUSH_OFF_COUPLING_DEG = 18.0
PUSH_OFF_KNEE_COUPLING_DEG = 15.0
# Stride length at free speed (in leg lengths) and its speed exponent (Grieve-type λ ∝ v̂^β).
FREE_STRIDE_LENGTH_LEGS = 1.42
FREE_DIMENSIONLESS_SPEED = 0.41
STRIDE_LENGTH_EXPONENT = 0.59
# The part of a participant's personal moment deviation that their kinematics do not show; the rest
# follows from their personal joint-angle deviations through the centre of pressure.
PERSONAL_MOMENT_HIDDEN_FRACTION = 0.5
# Per-stride joint-angle deviation (normative SDs) per unit of the phenotype's stride amplitude CV.
STRIDE_ANGLE_SD_PER_CV = 1.8
# Lag-1 correlation of consecutive stride-time deviations (gait stride intervals are persistent).
STRIDE_TIME_AUTOCORRELATION = 0.4


def bump(u: np.ndarray, centre: float, concentration: float) -> np.ndarray:
    """Smooth periodic window on the cycle, 1 at ``centre`` (von Mises shape)."""
    return np.exp(concentration * (np.cos(2.0 * np.pi * (u - centre)) - 1.0))


def periodic_lookup(curves: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Linear interpolation of curves ``(..., PHASE_GRID_POINTS)`` sampled on the cycle, at phases ``u`` (any real)."""
    position = np.mod(u, 1.0) * PHASE_GRID_POINTS
    lower = position.astype(np.intp)
    frac = position - lower
    lower %= PHASE_GRID_POINTS
    upper = (lower + 1) % PHASE_GRID_POINTS
    return curves[..., lower] * (1.0 - frac) + curves[..., upper] * frac


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _periodic_fine_grid(pct: np.ndarray, curves: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Resample curves given at ``pct`` (0..100, 100 ≡ 0) onto ``grid`` (0..1) with a periodic spline."""
    closed = curves.copy()
    ends = 0.5 * (closed[..., 0] + closed[..., -1])
    closed[..., 0] = ends
    closed[..., -1] = ends
    return CubicSpline(pct / 100.0, closed, axis=-1, bc_type="periodic")(grid)


@dataclass(frozen=True)
class NormativeCycles:
    """The normative curves of :data:`CURVE_QUANTITIES` on a fine periodic grid, ``(category, quantity, grid)``."""

    grid: np.ndarray
    mean: np.ndarray
    sd: np.ndarray

    @classmethod
    def load(cls) -> NormativeCycles:
        data = load_normative()
        grid = np.arange(PHASE_GRID_POINTS) / PHASE_GRID_POINTS
        mean = np.stack([data.mean[q] for q in CURVE_QUANTITIES], axis=1)
        sd = np.stack([data.sd[q] for q in CURVE_QUANTITIES], axis=1)
        return cls(grid, _periodic_fine_grid(data.pct, mean, grid), _periodic_fine_grid(data.pct, sd, grid))


@lru_cache(maxsize=1)
def normative_cycles() -> NormativeCycles:
    """The shared fine-grid normative cycles (computed once per process)."""
    return NormativeCycles.load()


def toe_off_phase(moment: np.ndarray, grid: np.ndarray) -> float:
    """Phase where a moment curve falls below :data:`TOE_OFF_MOMENT_NM_PER_KG` after its peak."""
    peak = int(np.argmax(moment))
    after = np.flatnonzero(moment[peak:] < TOE_OFF_MOMENT_NM_PER_KG)
    return float(grid[peak + after[0]]) if after.size else 0.62


@dataclass(frozen=True)
class StrideSpec:
    """One stride's realization. Deviations are in units of the normative SD."""

    start_s: float
    duration_s: float
    speed_mps: float
    stance_fraction: float
    pf_scale: float
    pf_shift: float
    angle_deviation: np.ndarray  # (4 angles, 3): constant, cos, sin
    moment_shape: np.ndarray  # (3,): centre-of-pressure path noise, sin(kπ s) coefficients over stance
    time_deviation: float  # standardized stride-time deviation (AR(1) state)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class SpeedCurves:
    """A participant's mean curves at one speed, in normative phase, with the normative SD and toe-off."""

    mean: np.ndarray  # (quantity, grid)
    sd: np.ndarray
    toe_off: float


class GaitPattern:
    """Turns a participant and a stride realization into joint angles and ankle moment."""

    def __init__(self, profile: ParticipantProfile) -> None:
        self.profile = profile
        self.cycles = normative_cycles()
        grid = self.cycles.grid
        harmonics = [np.ones_like(grid)]
        for h in range(1, PERSONAL_HARMONICS + 1):
            harmonics += [np.cos(2 * np.pi * h * grid), np.sin(2 * np.pi * h * grid)]
        self._personal_z = profile.phenotype.curve_deviation_sd @ np.stack(harmonics)
        self._cache: dict[tuple[int, bool], SpeedCurves] = {}

    # Speeds are quantized to 5 mm/s for caching; far below stride-to-stride variation.
    def curves_at(self, speed_mps: float, reference: bool = False) -> SpeedCurves:
        """The participant's curves at a speed; ``reference``: without their personal pelvis, hip and
        knee deviations and with only :data:`PERSONAL_MOMENT_HIDDEN_FRACTION` of their personal moment
        deviation (what the walker's centre-of-pressure path is calibrated to, so that the rest of a
        person's moment follows from how their shank moves over the foot)."""
        key = (round(speed_mps * 200.0), reference)
        cached = self._cache.get(key)
        if cached is None:
            cached = self._speed_curves(key[0] / 200.0, reference)
            self._cache[key] = cached
        return cached

    def _speed_curves(self, speed_mps: float, reference: bool) -> SpeedCurves:
        weights = speed_category_weights(max(speed_mps, 0.0), self.profile.leg_length_m)
        mean = np.tensordot(weights, self.cycles.mean, axes=1)
        sd = np.tensordot(weights, self.cycles.sd, axes=1)
        toe_off = toe_off_phase(mean[MOMENT_INDEX], self.cycles.grid)
        # Dynamic similarity: the normative moments are a reference walker's; a taller one's per kg are larger.
        size = size_factor(self.profile.height_m)
        mean[MOMENT_INDEX] *= size
        sd[MOMENT_INDEX] *= size
        personal = self._personal_z
        if reference:
            personal = personal.copy()
            personal[[PELVIS_INDEX, HIP_INDEX, KNEE_INDEX]] = 0.0
            personal[MOMENT_INDEX] *= PERSONAL_MOMENT_HIDDEN_FRACTION
        mean = mean + personal * sd
        self._apply_phenotype(mean, toe_off)
        return SpeedCurves(mean=mean, sd=sd, toe_off=toe_off)

    def _apply_phenotype(self, mean: np.ndarray, toe_off: float) -> None:
        """Post-stroke changes in place (all zero-effect for unimpaired phenotypes)."""
        ph = self.profile.phenotype
        u = self.cycles.grid
        in_stance = u < toe_off
        moment = mean[MOMENT_INDEX]
        push = np.where(in_stance, np.maximum(moment, 0.0), 0.0)
        plateau = push.max() * np.where(in_stance, np.sin(np.pi * np.minimum(u / toe_off, 1.0)), 0.0) ** 1.5
        shaped = (1.0 - ph.pf_plateau_fraction) * push + ph.pf_plateau_fraction * plateau
        mean[MOMENT_INDEX] = moment - push + ph.pf_moment_scale * shaped
        mean[ANKLE_INDEX] += ph.push_off_deficit_deg * bump(u, toe_off + 0.03, 30.0)
        mean[ANKLE_INDEX] -= ph.drop_foot_deg * bump(u, 0.90, 6.0)
        knee = mean[KNEE_INDEX]
        knee -= (1.0 - ph.swing_knee_flexion_scale) * np.maximum(knee - 10.0, 0.0) * bump(u, 0.72, 6.0)
        mean[HIP_INDEX] += ph.hip_extension_deficit_deg * bump(u, 0.52, 10.0)

    def nominal_stride_s(self, speed_mps: float) -> float:
        """Stride time from a speed-dependent dimensionless stride length."""
        leg = self.profile.leg_length_m
        v_hat = max(speed_mps, 0.05) / np.sqrt(STANDARD_GRAVITY_MPS2 * leg)
        length_legs = FREE_STRIDE_LENGTH_LEGS * (v_hat / FREE_DIMENSIONLESS_SPEED) ** STRIDE_LENGTH_EXPONENT
        return float(length_legs * self.profile.phenotype.stride_length_scale * leg / max(speed_mps, 0.05))

    def draw_stride(
        self, previous: StrideSpec | None, start_s: float, speed_mps: float, rng: np.random.Generator
    ) -> StrideSpec:
        """Draw the next stride; stride-time deviations are AR(1) across strides."""
        ph = self.profile.phenotype
        rho = STRIDE_TIME_AUTOCORRELATION
        innovation = rng.standard_normal()
        z = innovation if previous is None else rho * previous.time_deviation + np.sqrt(1 - rho**2) * innovation
        duration = self.nominal_stride_s(speed_mps) * (1.0 + ph.stride_time_cv * z)
        toe_off = self.curves_at(speed_mps).toe_off
        stance = toe_off + ph.stance_fraction_offset + 0.3 * ph.stride_time_cv * rng.standard_normal()
        angle_sd = STRIDE_ANGLE_SD_PER_CV * ph.stride_amplitude_cv
        return StrideSpec(
            start_s=start_s,
            # On the 100 Hz grid, so that each stride's initial contact falls on a sample.
            duration_s=round(float(np.clip(duration, 0.7, 2.5)), 2),
            speed_mps=speed_mps,
            stance_fraction=float(np.clip(stance, 0.5, 0.8)),
            pf_scale=float(max(1.0 + ph.stride_amplitude_cv * rng.standard_normal(), 0.3)),
            pf_shift=float(ph.pf_timing_shift_pct / 100.0),
            angle_deviation=rng.normal(0.0, angle_sd, (len(ANGLE_QUANTITIES), 3)),
            moment_shape=rng.normal(0.0, ph.moment_shape_noise, 3),
            time_deviation=float(z),
        )

    def nominal(self, spec: StrideSpec) -> StrideSpec:
        """The stride with its timing but without its realization: the participant's mean pattern at its speed."""
        return replace(
            spec,
            pf_scale=1.0,
            pf_shift=self.profile.phenotype.pf_timing_shift_pct / 100.0,
            angle_deviation=np.zeros_like(spec.angle_deviation),
            moment_shape=np.zeros_like(spec.moment_shape),
        )

    def normative_phase(self, spec: StrideSpec, phase: np.ndarray) -> np.ndarray:
        """Map stride phase to normative phase so that toe-off lands at the stride's stance fraction."""
        toe_off = self.curves_at(spec.speed_mps).toe_off
        s = spec.stance_fraction
        a = (toe_off - s) / (1.0 - np.cos(2.0 * np.pi * s))
        return phase + a * (1.0 - np.cos(2.0 * np.pi * phase))

    def angles_deg(self, spec: StrideSpec, phase: np.ndarray, reference: bool = False) -> np.ndarray:
        """(4, n) pelvis tilt, hip flexion, knee flexion, ankle dorsiflexion of one stride realization."""
        curves = self.curves_at(spec.speed_mps, reference)
        u = self.normative_phase(spec, phase)
        angles = slice(0, len(ANGLE_QUANTITIES))
        basis = np.stack([np.ones_like(u), np.cos(2 * np.pi * u), np.sin(2 * np.pi * u)])
        mean = periodic_lookup(curves.mean[angles], u)
        sd = periodic_lookup(curves.sd[angles], u)
        out = mean + sd * (spec.angle_deviation @ basis)
        push = spec.pf_scale - 1.0
        out[ANKLE_INDEX] -= push * PUSH_OFF_COUPLING_DEG * bump(u, curves.toe_off - 0.12, 5.0)
        out[KNEE_INDEX] += push * PUSH_OFF_KNEE_COUPLING_DEG * bump(u, curves.toe_off + 0.06, 14.0)
        return out

    def moment_nm_per_kg(self, spec: StrideSpec, phase: np.ndarray, reference: bool = False) -> np.ndarray:
        """The participant's curve-model ankle moment (plantarflexor positive) of one stride.

        The walker uses it for the nominal stride (:meth:`nominal`, ``reference=True``) only, as the
        target its centre-of-pressure path is calibrated to; the recorded moment comes from inverse dynamics.
        """
        curves = self.curves_at(spec.speed_mps, reference)
        toe_off = curves.toe_off
        u = self.normative_phase(spec, phase)
        in_stance = u < toe_off
        stance_u = np.clip(u / toe_off, 0.0, 1.0)
        u_shifted = np.where(in_stance, u - spec.pf_shift * np.sin(np.pi * stance_u), u)
        moment = periodic_lookup(curves.mean[MOMENT_INDEX], u_shifted)
        sd = periodic_lookup(curves.sd[MOMENT_INDEX], u_shifted)
        shape = sum(c * np.sin((k + 1) * np.pi * stance_u) for k, c in enumerate(spec.moment_shape))
        moment = moment + (spec.pf_scale - 1.0) * np.maximum(moment, 0.0) * in_stance
        return moment + np.where(in_stance, sd * shape, 0.0)
