"""Augmentations keep the sensor channels physically consistent and are redrawn each call."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estimator.data.augment import AugmentConfig, augment_chunks, rotate_segment
from estimator.data.windows import Chunks
from estimator.runtime import channels

NAMES = channels.MODEL_CHANNELS
RATE_HZ = channels.SAMPLE_RATE_HZ
L = 200


def _body_gyro_dps(angles_deg: np.ndarray) -> np.ndarray:
    """Body-frame angular rate of an Euler-angle trajectory (L, 3), by central differences of R."""
    r = Rotation.from_euler("xyz", angles_deg, degrees=True)
    dr = (r[:-2].inv() * r[2:]).as_rotvec() * RATE_HZ / 2.0  # rotation over 2 samples
    return np.rad2deg(dr)


def _segment_motion(phase0: float) -> np.ndarray:
    """A smooth 3-D swing: sagittal ±30°, roll ±6°, yaw ±8° at about 1 Hz."""
    t = np.arange(L) / RATE_HZ
    w = 2 * np.pi * 0.9
    return np.stack([6 * np.sin(w * t + phase0), 30 * np.sin(w * t + phase0 + 0.3), 8 * np.cos(w * t + phase0)], 1)


def _chunks(n: int = 3) -> Chunks:
    """n chunks of MODEL_CHANNELS whose gyros are the exact body rates of their angles."""
    x = np.zeros((n, len(NAMES), L), np.float32)
    for i in range(n):
        for s, seg in enumerate(("thigh", "shank")):
            angles = _segment_motion(0.7 * s + 0.2 * i)
            idx_a = [NAMES.index(channels.imu_column(seg, "angle", a)) for a in channels.AXES]
            idx_g = [NAMES.index(channels.imu_column(seg, "gyro", a)) for a in channels.AXES]
            x[i, idx_a, :] = angles.T
            gyro = _body_gyro_dps(angles)
            x[i, idx_g, :] = np.vstack([gyro[:1], gyro, gyro[-1:]]).T  # ends: nearest rate
        x[i, NAMES.index("foot_gyro_y_dps"), :] = 100.0 * np.sin(np.arange(L) / 10.0)
    y = np.tile(np.sin(np.arange(L) / 15.0).astype(np.float32), (n, 1))
    mask = np.tile(np.arange(L) >= 56, (n, 1))
    return Chunks(x, y, (y > 0).astype(np.float32), mask, 57)


def _gyro_error_dps(chunks: Chunks) -> float:
    """Largest difference between each segment's gyro and the body rate of its angles."""
    worst = 0.0
    for i in range(len(chunks)):
        for seg in ("thigh", "shank"):
            idx_a = [NAMES.index(channels.imu_column(seg, "angle", a)) for a in channels.AXES]
            idx_g = [NAMES.index(channels.imu_column(seg, "gyro", a)) for a in channels.AXES]
            derived = _body_gyro_dps(chunks.x[i, idx_a, :].T.astype(np.float64))
            worst = max(worst, float(np.abs(derived - chunks.x[i, idx_g, 1:-1].T)[2:-2].max()))
    return worst


def test_test_data_is_consistent_to_begin_with() -> None:
    assert _gyro_error_dps(_chunks()) < 0.01


@pytest.mark.parametrize("name", ["rotation", "mirror"])
def test_rotation_and_mirror_keep_gyro_and_orientation_consistent(name: str) -> None:
    chunks = _chunks()
    out = augment_chunks(
        chunks, NAMES, AugmentConfig(enabled=(name,), rotation_deg=15.0, heading_deg=10.0), np.random.default_rng(0)
    )
    assert _gyro_error_dps(out) < 0.05
    assert np.abs(out.x - chunks.x).max() > 1.0  # it did change the sensors' view
    np.testing.assert_array_equal(out.y_nm_per_kg, chunks.y_nm_per_kg)  # the ankle moment did not change
    np.testing.assert_array_equal(out.mask, chunks.mask)


def test_rotation_is_a_mounting_rotation_of_the_stated_size() -> None:
    angles = _segment_motion(0.0)
    q = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(12.0)])
    new_angles, _ = rotate_segment(angles, None, q)
    relative = Rotation.from_euler("xyz", angles, degrees=True).inv() * Rotation.from_euler(
        "xyz", new_angles, degrees=True
    )
    np.testing.assert_allclose(np.rad2deg(relative.magnitude()), 12.0, atol=1e-6)
    chunks = _chunks(20)
    out = augment_chunks(
        chunks,
        NAMES,
        AugmentConfig(enabled=("rotation",), rotation_deg=15.0, heading_deg=0.0),
        np.random.default_rng(1),
    )
    thigh = [NAMES.index(channels.imu_column("thigh", "angle", a)) for a in channels.AXES]
    for i in range(len(chunks)):
        r0 = Rotation.from_euler("xyz", chunks.x[i, thigh, :].T, degrees=True)
        r1 = Rotation.from_euler("xyz", out.x[i, thigh, :].T.astype(np.float64), degrees=True)
        magnitude = np.rad2deg((r0.inv() * r1).magnitude())
        assert magnitude.max() <= 15.0 + 1e-3 and np.ptp(magnitude) < 1e-3  # one fixed rotation per chunk


def test_warp_resamples_consistently_and_keeps_the_ends() -> None:
    chunks = _chunks()
    out = augment_chunks(chunks, NAMES, AugmentConfig(enabled=("warp",), warp_amplitude=0.15), np.random.default_rng(2))
    assert _gyro_error_dps(out) < 1.0  # gyros scaled by the local rate ds/dτ (rate error of linear resampling)
    angles = [i for i, n in enumerate(NAMES) if "_angle_" in n]
    np.testing.assert_allclose(out.x[:, angles][:, :, [0, -1]], chunks.x[:, angles][:, :, [0, -1]], atol=1e-4)
    assert np.abs(out.y_nm_per_kg - chunks.y_nm_per_kg).max() > 0.01
    assert not out.mask[:, :56].any()


def test_tempo_slows_half_the_chunks_to_one_uniform_rate() -> None:
    chunks = _chunks(200)
    out = augment_chunks(chunks, NAMES, AugmentConfig(enabled=("tempo",), tempo_min=0.7), np.random.default_rng(6))
    assert _gyro_error_dps(out) < 1.0  # gyros scaled by k with the angles they belong to
    foot = NAMES.index("foot_gyro_y_dps")  # 100·sin(t/10) read at s = τ₀ + k·τ: 100·k·sin((τ₀ + kτ)/10)
    tau = np.arange(L)
    k_fit = []
    for i in range(len(out)):
        amplitude = np.abs(out.x[i, foot]).max() / 100.0
        k = amplitude if amplitude < 0.999 else 1.0
        starts = np.linspace(0.0, (1.0 - k) * (L - 1), 400)
        fits = [np.abs(out.x[i, foot] - 100.0 * k * np.sin((t0 + k * tau) / 10.0)).max() for t0 in starts]
        assert min(fits) < 2.0  # one uniform rate from one start (2 % of the swing), never past the end
        k_fit.append(k)
    slowed = np.array(k_fit) < 0.999
    assert 0.4 < slowed.mean() < 0.6 and np.min(k_fit) >= 0.7 - 1e-3
    unchanged = ~slowed
    np.testing.assert_allclose(out.x[unchanged], chunks.x[unchanged], atol=1e-4)
    assert not out.mask[:, :56].any() and "tempo" not in AugmentConfig().enabled
    with pytest.raises(ValueError, match="slowest tempo"):
        AugmentConfig(tempo_min=0.0)


def test_noise_and_bias_have_the_stated_size() -> None:
    chunks = _chunks(50)
    cfg = AugmentConfig(enabled=("noise",), gyro_noise_dps=3.0, angle_noise_deg=0.5)
    diff = augment_chunks(chunks, NAMES, cfg, np.random.default_rng(3)).x - chunks.x
    gyro = [i for i, n in enumerate(NAMES) if "_gyro_" in n]
    assert np.std(diff[:, gyro, :]) == pytest.approx(3.0, rel=0.05)
    assert np.abs(diff[:, NAMES.index(channels.ENCODER), :]).max() == 0.0  # the encoder is no IMU channel
    bias = (
        augment_chunks(chunks, NAMES, AugmentConfig(enabled=("bias",), gyro_bias_dps=4.0), np.random.default_rng(4)).x
        - chunks.x
    )
    assert np.ptp(bias[:, gyro, :], axis=2).max() < 1e-3  # constant over a chunk
    assert np.std(bias[:, gyro, 0]) == pytest.approx(4.0, rel=0.2)


def test_encoder_gets_an_unknown_zero_and_a_small_lag_only() -> None:
    chunks = _chunks(200)
    enc = NAMES.index(channels.ENCODER)
    chunks.x[:, enc, :] = 10.0 * np.sin(np.arange(L) / 8.0)
    config = AugmentConfig(enabled=("encoder",), encoder_offset_deg=4.0, encoder_lag_samples=3)
    out = augment_chunks(chunks, NAMES, config, np.random.default_rng(3))
    others = [i for i in range(len(NAMES)) if i != enc]
    np.testing.assert_array_equal(out.x[:, others, :], chunks.x[:, others, :])
    lags, offsets = [], []
    for i in range(len(out)):
        fits = {lag: out.x[i, enc, 20:] - chunks.x[i, enc, 20 - lag : L - lag] for lag in range(4)}
        lag = min(fits, key=lambda k: float(np.ptp(fits[k])))
        assert np.ptp(fits[lag]) < 1e-4  # a pure shift plus a constant
        lags.append(lag)
        offsets.append(float(fits[lag].mean()))
    assert set(lags) == {0, 1, 2, 3}
    assert 3.0 < np.std(offsets) < 5.0 and abs(np.mean(offsets)) < 1.0
    assert "encoder" in AugmentConfig().enabled  # part of --augment default


def test_each_call_draws_anew() -> None:
    chunks, rng = _chunks(), np.random.default_rng(5)
    a, b = (augment_chunks(chunks, NAMES, AugmentConfig(), rng).x for _ in range(2))
    assert np.abs(a - b).max() > 0.1


def test_bad_configurations_are_named() -> None:
    with pytest.raises(ValueError, match="unknown augmentation.*spin"):
        AugmentConfig(enabled=("rotation", "spin"))
    with pytest.raises(ValueError, match="rotation_deg"):
        AugmentConfig(rotation_deg=-1.0)
    with pytest.raises(ValueError, match="time-warp amplitude"):
        AugmentConfig(warp_amplitude=0.7)
    with pytest.raises(ValueError, match="--augment needs"):
        AugmentConfig.from_names(",")
    with pytest.raises(ValueError, match="chunks have 16 channels"):
        augment_chunks(_chunks(), NAMES[:5], AugmentConfig(), np.random.default_rng(0))
    assert AugmentConfig.from_names("none") is None
    some, every = AugmentConfig.from_names("rotation, warp"), AugmentConfig.from_names("all")
    assert some is not None and some.enabled == ("rotation", "warp")
    assert every is not None and "mirror" in every.enabled
