"""Stance-aware assistance: no plantarflexion torque in swing, a dorsiflexion floor only where enabled,
smooth fades, clamps after the profile, TCN1OUT refused; and the comparison with proportional."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.assistance_profile import FADE_S, StanceAwareProfile, validate_profile
from hardware.channel import Rearm, Start
from hardware.profile_comparison import compare_profiles
from hardware.rig import build_rig, validate_config
from hardware.stride_monitor import StanceHysteresis
from hardware.torque_command import GainRamp, TorqueCommander, TorqueLimits
from tests.helpers.hardware import ScriptedEstimator, SyntheticSource, immediate_ack, make_config

FADE_TICKS = round(FADE_S / 0.01)


def shaped(
    profile: StanceAwareProfile, torque_nm: float, p_stance: list[float], floor_scale: float = 1.0
) -> list[float]:
    return [profile.shape(torque_nm, p, floor_scale) for p in p_stance]


def test_plantarflexion_only_in_stance_faded_over_a_few_ticks() -> None:
    profile = StanceAwareProfile()
    swing = shaped(profile, 10.0, [0.1] * 3)
    assert swing == [0.0] * 3
    into_stance = shaped(profile, 10.0, [0.5, 0.7] + [0.9] * 8)  # 0.5: hysteresis keeps swing
    assert into_stance[0] == 0.0
    assert into_stance[1 : 2 + FADE_TICKS] == pytest.approx([2.0, 4.0, 6.0, 8.0, 10.0, 10.0])
    out_of_stance = shaped(profile, 10.0, [0.45] * 2 + [0.2] * 8)  # 0.45: still stance
    assert out_of_stance[:2] == [10.0, 10.0] and out_of_stance[2:8] == pytest.approx([8.0, 6.0, 4.0, 2.0, 0.0, 0.0])
    assert shaped(profile, -3.0, [0.1]) == [-3.0]  # dorsiflexion passes in swing
    profile.reset()
    assert shaped(profile, 10.0, [0.9]) == [pytest.approx(2.0)]  # after arming: fades in from swing


def test_dorsiflexion_floor_only_where_enabled_and_scaled_by_the_ramp() -> None:
    plain = StanceAwareProfile()
    assert shaped(plain, 1.0, [0.1]) == [0.0]
    floor = StanceAwareProfile(swing_df_floor_nm=2.0)
    assert shaped(floor, 1.0, [0.1, 0.1]) == [-2.0, -2.0]
    assert shaped(floor, -3.0, [0.1]) == [-3.0]  # more dorsiflexion than the floor passes
    assert shaped(floor, 1.0, [0.1], floor_scale=0.25) == [-0.5]  # ramping up after arming
    assert shaped(floor, 1.0, [0.1], floor_scale=0.0) == [0.0]
    assert shaped(floor, 4.0, [0.9] * FADE_TICKS)[-1] == pytest.approx(4.0)  # no floor in stance


def test_clamps_apply_after_the_profile() -> None:
    gain = GainRamp(1.0)
    gain.applied = 1.0
    profile = StanceAwareProfile(swing_df_floor_nm=5.0)
    commander = TorqueCommander(70.0, TorqueLimits(25.0), gain, profile)
    for _ in range(FADE_TICKS):
        stance = commander.command_nm(1.0, 0.01, True, p_stance=0.9)
    assert stance == 25.0  # 70 Nm shaped, then clamped
    assert commander.command_nm(-1.0, 0.01, True, p_stance=0.1) == -25.0
    assert commander.command_nm(1.0, 0.01, False, p_stance=0.9) == 0.0 and profile.weight == 0.0


def test_bad_settings_are_refused_with_clear_errors() -> None:
    for profile, floor, match in (
        ("spline", None, "assistance_profile must be one of"),
        ("stance_aware", 0.0, r"swing_df_floor_nm must be within \(0, 5\]"),
        ("stance_aware", 6.0, r"swing_df_floor_nm must be within \(0, 5\]"),
        ("stance_aware", math.nan, "swing_df_floor_nm must be within"),
        ("proportional", 1.0, "swing_df_floor_nm needs assistance_profile 'stance_aware'"),
    ):
        with pytest.raises(ValueError, match=match):
            validate_profile(profile, floor)
    with pytest.raises(ValueError, match="assistance_profile must be one of"):
        validate_config(make_config(assistance_profile="spline"))


class Tcn1outEstimator(ScriptedEstimator):
    kind = "tcn1out"
    model_id = "one-head"


def test_a_model_without_a_stance_head_is_refused() -> None:
    with pytest.raises(ValueError, match="needs a model with a stance head .* one-head is tcn1out"):
        build_rig(make_config(assistance_profile="stance_aware"), realtime=False, estimator=Tcn1outEstimator())


class Tcn2outEstimator(ScriptedEstimator):
    kind = "tcn2out"


def test_loop_commands_no_plantarflexion_in_predicted_swing() -> None:
    config = make_config(assistance_profile="stance_aware", swing_df_floor_nm=1.5)
    rig = build_rig(config, realtime=False, estimator=Tcn2outEstimator(), source=SyntheticSource())
    try:
        assert immediate_ack(rig.loop, Start()).ok and rig.loop.handle(Rearm()) is None
        records = rig.loop.run_simulated(700)
        assert rig.loop.state == "armed" and not rig.loop.safety.history
    finally:
        rig.close()
    hysteresis = StanceHysteresis()
    stance = np.array([hysteresis.update(r.p_stance) for r in records])
    command = np.array([r.command_nm for r in records])
    enabled = np.array([r.command_nm != 0.0 for r in records])
    # the scripted estimate is always plantarflexion (0.2..1.0 Nm/kg); swing for a whole fade: only the floor
    settled_swing = np.array([not stance[max(i - FADE_TICKS, 0) : i + 1].any() for i in range(len(stance))]) & enabled
    assert settled_swing.sum() > 100 and stance[enabled].sum() > 100
    assert (command[settled_swing] < 0.0).all() and command[settled_swing].min() >= -1.5 - 1e-9
    assert command[stance & enabled].max() > 5.0
    # fades: a stance change moves the command by at most about a fifth of the torque per tick, never all of it
    assisted = command[np.flatnonzero(enabled)[0] :]
    assert np.abs(np.diff(assisted)).max() < 0.3 * assisted.max()


def test_stance_aware_removes_late_swing_plantarflexion_of_proportional() -> None:
    profiles = compare_profiles(duration_s=6.0)["profiles"]
    assert isinstance(profiles, list)
    proportional, stance_aware = profiles
    assert proportional["profile"] == "proportional" and stance_aware["profile"] == "stance_aware"
    # Late swing is judged on the walker's true stance: what is left is where the model still predicts
    # stance after the real toe-off (a limit of the profile, docs/safety.md), so it shrinks, not vanishes.
    # A model whose own estimate already falls in swing leaves proportional little to remove (the default
    # of 2026-12-23: 0.6 Nm against 2.7 Nm before; that of 2026-12-24: none in late swing), so the residual
    # is also bounded by 3 % of the stance peak. The mechanism itself is the scripted test above.
    late_proportional = proportional["command_pf_peak_late_swing_nm"]
    residual_bound = max(0.5 * late_proportional, 0.03 * stance_aware["command_pf_peak_stance_nm"])
    assert stance_aware["command_pf_peak_late_swing_nm"] <= residual_bound
    assert (
        stance_aware["command_pf_impulse_swing_nm_s_per_stride"]
        < proportional["command_pf_impulse_swing_nm_s_per_stride"]
    )
    assert stance_aware["command_pf_peak_stance_nm"] == pytest.approx(
        proportional["command_pf_peak_stance_nm"], rel=0.05
    )
