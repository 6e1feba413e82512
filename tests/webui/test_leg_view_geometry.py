"""The 3D leg view's kinematic chain and torque arc (server/leg_view.py), without a browser."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from server.leg_view import (
    ANKLE_HEIGHT_M,
    HIP_HEIGHT_M,
    SHANK_LENGTH_M,
    THIGH_LENGTH_M,
    THROTTLE_SCRIPT,
    TORQUE_ARC_RADIUS_M,
    LegView,
    inject_throttle,
    leg_pose,
    torque_arc_points,
)
from tests.helpers.hardware import make_telemetry

UPRIGHT = {"thigh": (0.0, 0.0, 0.0), "shank": (0.0, 0.0, 0.0), "foot": (0.0, 0.0, 0.0)}


def test_upright_leg_stacks_the_segments_vertically() -> None:
    pose = leg_pose(UPRIGHT)
    assert pose.knee_m == pytest.approx([0.0, 0.0, HIP_HEIGHT_M - THIGH_LENGTH_M])
    assert pose.ankle_m == pytest.approx([0.0, 0.0, HIP_HEIGHT_M - THIGH_LENGTH_M - SHANK_LENGTH_M])
    assert pose.ankle_m[2] > ANKLE_HEIGHT_M - 0.05


def test_pitch_swings_the_segment_in_the_sagittal_plane_and_heading_is_removed() -> None:
    # Sensor z runs proximally: pitching the thigh by θ about +y moves the knee to x = −L sin θ.
    pose = leg_pose({**UPRIGHT, "thigh": (0.0, 30.0, 0.0)})
    assert pose.knee_m[0] == pytest.approx(-THIGH_LENGTH_M * np.sin(np.deg2rad(30.0)))
    assert pose.knee_m[1] == pytest.approx(0.0)
    turned = leg_pose({seg: (0.0, 30.0 if seg == "thigh" else 0.0, 75.0) for seg in UPRIGHT})
    assert turned.knee_m == pytest.approx(pose.knee_m), "a common heading must not move the leg"


def test_torque_arc_grows_with_magnitude_and_turns_with_the_sign() -> None:
    ankle = np.array([0.0, 0.0, 0.1])
    small, large = torque_arc_points(ankle, 5.0), torque_arc_points(ankle, 30.0)
    arc_length = lambda pts: float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())  # noqa: E731
    assert arc_length(large) > 4 * arc_length(small)
    assert np.linalg.norm(large - ankle, axis=1) == pytest.approx(TORQUE_ARC_RADIUS_M)
    assert np.allclose(large[:, 1], 0.0), "the arc lies in the sagittal plane"
    dorsi = torque_arc_points(ankle, -30.0)
    assert dorsi[0] == pytest.approx(large[-1]) and dorsi[-1] == pytest.approx(large[0])


def test_update_ignores_incomplete_or_invalid_orientations_and_keeps_the_latest() -> None:
    view = LegView()
    view.update({"thigh": (0, 0, 0)}, 5.0, True)
    view.update({**UPRIGHT, "shank": (float("nan"), 0.0, 0.0)}, 5.0, True)
    assert view._pending is None
    view.update(UPRIGHT, float("nan"), False)
    view.update({**UPRIGHT, "foot": (0.0, 10.0, 0.0)}, 12.5, True)
    assert view._pending is not None
    pose, torque_nm, stance = view._pending
    assert pose["foot"] == (0.0, 10.0, 0.0) and torque_nm == 12.5 and stance is True
    assert not view.available and view.error == "not started"


def test_started_view_serves_the_viser_client_on_loopback_only() -> None:
    import httpx

    view = LegView()
    view.start()
    try:
        assert view.available, view.error
        assert view.host == "127.0.0.1"
        page = httpx.get(f"http://127.0.0.1:{view.port}/", timeout=5.0)
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        view._apply(dict(UPRIGHT), -8.0, False)  # posing works on the real scene
        assert view._handles["torque_label"].text == "DF 8.0 Nm"
        assert view._handles["stance_label"].text == "SWING"
    finally:
        view.stop()
    assert not view.available


def test_show_telemetry_takes_the_latest_sample_and_falls_back_to_p_stance() -> None:
    view = LegView()
    nan = float("nan")
    batch = dataclasses.replace(
        make_telemetry(2),
        measured_nm=np.array([1.0, 9.5], np.float32),
        stance=np.array([nan, nan], np.float32),
        p_stance=np.array([0.1, 0.8], np.float32),
        orientation_deg=dict(UPRIGHT),
    )
    view.show_telemetry(batch)
    assert view._pending is not None
    _, torque_nm, stance = view._pending
    assert torque_nm == pytest.approx(9.5) and stance is True
    batch.stance = np.array([1.0, 0.0], np.float32)
    view.show_telemetry(batch)
    assert view._pending is not None and view._pending[2] is False, "ground-truth stance wins when known"


def test_the_frame_rate_cap_goes_first_into_the_viewer_page_head() -> None:
    page = b'<!doctype html>\n<html lang="en">\n  <HEAD data-x="1">\n    <script>viser()</script></head></html>'
    injected = inject_throttle(page)
    head_end = injected.index(b'data-x="1">') + len(b'data-x="1">')
    assert injected[head_end : head_end + len(THROTTLE_SCRIPT)] == THROTTLE_SCRIPT
    assert injected.index(THROTTLE_SCRIPT) < injected.index(b"viser()")
    assert injected.replace(THROTTLE_SCRIPT, b"") == page
    with pytest.raises(ValueError, match="has no <head>"):
        inject_throttle(b"<html><body>no head</body></html>")
