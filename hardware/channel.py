"""The contract between the server and the loop process: what crosses the process boundary.

Everything here is plain typed data, picklable, and imports nothing else of ``hardware``, so both
sides (and the dashboard, through ``GET /api/vocabulary``) can depend on it without pulling in the
loop. docs/loop-channel.md describes the protocol these types travel in.

* Vocabularies: :class:`LoopState`, :class:`FaultCode`, :class:`SourceName` (``StrEnum``: each
  member *is* its string, so it compares, pickles and serialises as the bare word).
* Commands, server → loop, one :class:`Ack` each: :data:`Command`.
* Records, loop → server: :class:`Telemetry` batches carrying :class:`LoopHealth`,
  :class:`FaultRecord`, :class:`StrideEvent` and :class:`ScaleChange` records.
* :class:`LoopConfig`: everything a loop process is started with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from estimator.runtime.channels import SAMPLE_PERIOD_S
from estimator.runtime.gait_cycle import StridePeaks
from estimator.runtime.leg_side import LegSide

DEFAULT_UNSURE_STRIDES: int = 3  # "lower assistance when unsure" acts after this many low strides


# -- vocabularies -----------------------------------------------------------------------------------
class LoopState(StrEnum):
    """The loop's state; only ``armed`` commands torque."""

    STOPPED = "stopped"  # not streaming
    DISARMED = "disarmed"  # streaming and estimating, zero torque
    ARMED = "armed"  # assisting
    FAULTED = "faulted"  # zero torque, latched until a re-arm
    PAUSED = "paused"  # the operator paused: gain ramped to zero, MCU disarmed, no fault


class FaultCode(StrEnum):
    """Fault codes, as recorded and shown to the operator (docs/safety.md)."""

    SENSOR_STALE = "sensor_stale"
    SENSOR_NAN = "sensor_nan"
    SENSOR_OUT_OF_RANGE = "sensor_out_of_range"
    SENSOR_ERROR = "sensor_error"
    SOURCE_ENDED = "source_ended"  # a finite source (a replayed trial) ran out: the session is complete
    ESTIMATE_NAN = "estimate_nan"
    ESTIMATE_OUT_OF_RANGE = "estimate_out_of_range"
    LOOP_OVERRUN = "loop_overrun"
    CAN_SEND_FAILED = "can_send_failed"
    CAN_BUS_ERROR = "can_bus_error"
    MCU_TIMEOUT = "mcu_timeout"
    MCU_FAULT = "mcu_fault"
    SERVER_LOST = "server_lost"
    DASHBOARD_LOST = "dashboard_lost"
    ESTOP = "estop"


class SourceName(StrEnum):
    """Where the loop's sensor samples come from."""

    SIMULATED = "simulated"  # a simulated participant walking against the simulated exo
    REPLAY = "replay"  # a recorded trial file, played back at 100 Hz
    HARDWARE = "hardware"  # Xsens IMUs on serial ports, the exo's MCU on a CAN interface


# -- commands, server → loop ------------------------------------------------------------------------
@dataclass(frozen=True)
class Start:
    """Begin streaming and estimating, disarmed (zero torque)."""


@dataclass(frozen=True)
class Stop:
    """Zero torque, disarm the MCU and stop streaming."""


@dataclass(frozen=True)
class SetGain:
    gain_fraction: float


@dataclass(frozen=True)
class EStop:
    reason: str = "operator"


@dataclass(frozen=True)
class Rearm:
    """Clear latched faults and arm (acknowledged once the MCU confirms the arm sequence)."""


@dataclass(frozen=True)
class Pause:
    """Ramp the applied gain to zero with the usual ramp, then disarm the MCU: no fault (state
    ``paused``). The operator's gain target is kept for :class:`Resume`."""


@dataclass(frozen=True)
class Resume:
    """From ``paused``: arm again through the :class:`Rearm` path (acknowledged once the MCU confirms)
    and ramp back to the operator's target; during the ramp down, cancel it."""


@dataclass(frozen=True)
class Shutdown:
    """Zero torque, disarm and end the loop process."""


Command = Start | Stop | SetGain | EStop | Rearm | Pause | Resume | Shutdown


@dataclass(frozen=True)
class Ack:
    """The loop's answer to one command: whether it was done, why not, and the state after it.

    ``seq`` numbers the loop's Acks in the order it sent them (1, 2, ...; 0: an Ack the server
    made up for a command that got no answer), so that the server can order them against
    telemetry, which carries ``Telemetry.acks_sent``."""

    command: str
    ok: bool
    message: str
    state: LoopState
    seq: int = 0


# -- records, loop → server -------------------------------------------------------------------------
@dataclass
class LoopHealth:
    """Timing and error statistics over the last 60 s (p99 in µs); e-stop latency from the bus tap."""

    period_jitter_us_p99: float = 0.0
    compute_us_p99: float = 0.0
    period_jitter_us_p50: float = 0.0
    period_jitter_us_max: float = 0.0
    deadline_misses: int = 0
    can_errors: int = 0
    overruns: int = 0
    ticks: int = 0
    skipped_ticks: int = 0
    estop_latency_ms_p99: float = math.nan
    estops_measured: int = 0
    # Which actuator runs (hardware.actuators.base.ActuatorName) and its health: temperature (NaN:
    # not reported, as by the ExoStride MCU), latched fault bits ("" none), a reply within 25 ms.
    actuator: str = "exostride"
    actuator_temperature_c: float = math.nan
    actuator_fault: str = ""
    actuator_link_ok: bool = False


@dataclass(frozen=True)
class FaultRecord:
    """One detected fault: loop-clock time, UTC wall time, code and a human-readable message."""

    time_s: float
    wall_time_utc: str
    code: FaultCode
    message: str


@dataclass(frozen=True)
class StrideEvent:
    """One completed stride: peaks of the ground truth (None when unknown), of the raw estimate and
    of the delivered (filtered) estimate (None when the loop gave none for part of the stride)."""

    start_s: float
    duration_s: float
    gt: StridePeaks | None
    estimate: StridePeaks
    delivered: StridePeaks | None = None


@dataclass(frozen=True)
class ScaleChange:
    """One change of the confidence scale of the gain, for the audit trail (who: the system)."""

    time_s: float
    old_scale: float
    new_scale: float
    reason: str


@dataclass
class Telemetry:
    """One batch of ticks (4 = 25 Hz by default), with state, health, new strides and new faults.

    Per tick: the loop's signals, the 16 model inputs (``features``, NaN on unusable ticks) and the
    raw sensor row (``imu27`` (n, 27) in ``IMU_COLUMNS`` order, ``encoder_deg``, ``speed_mps``,
    ``vertical_grf_n``; NaN where the source does not know them), so that a recording can be
    exported as a complete trial file (docs/data-format.md).
    """

    seq: int
    time_s: np.ndarray
    estimate_nm_per_kg: np.ndarray
    filtered_nm_per_kg: np.ndarray
    ground_truth_nm_per_kg: np.ndarray
    command_nm: np.ndarray
    measured_nm: np.ndarray
    p_stance: np.ndarray
    stance: np.ndarray
    features: np.ndarray
    imu27: np.ndarray
    encoder_deg: np.ndarray
    speed_mps: np.ndarray
    vertical_grf_n: np.ndarray
    gain_target: float
    gain_applied: float
    state: LoopState
    strides: list[StrideEvent]
    health: LoopHealth
    faults: list[FaultRecord]
    orientation_deg: dict[str, tuple[float, float, float]]
    dropped_batches: int = 0
    # The source ran out (a replayed trial without looping): this batch holds the last samples.
    source_ended: bool = False
    # Per tick: the estimate's confidence in [0, 1], NaN unknown (None: a sender without it).
    confidence: np.ndarray | None = None
    # The confidence scale of the gain at the batch's end, whether the setting is on, and its changes.
    assist_scale: float = 1.0
    lower_gain_when_unsure: bool = False
    scale_changes: list[ScaleChange] = field(default_factory=list)
    # Armed with the gain ramping to zero after a Pause (the state turns "paused" at zero).
    pausing: bool = False
    # How many Acks the loop had sent by this batch's last tick: an Ack whose ``seq`` is higher came
    # after those ticks, so its state is newer than the batch's (Acks and telemetry travel apart).
    acks_sent: int = 0


# -- how a loop is started --------------------------------------------------------------------------
@dataclass(frozen=True)
class LoopConfig:
    """Everything a loop process needs; checked by :func:`hardware.rig.validate_config` before spawning."""

    session_id: int
    body_mass_kg: float
    gain_fraction: float
    max_torque_nm: float
    model_path: str
    source: SourceName
    # The source's own options (``hardware.rig.SOURCES`` documents each source's).
    source_options: dict[str, Any] = field(default_factory=dict)
    # The participant's height, which a size-scaled model scales its estimate by (estimator.runtime.body_size);
    # None: not recorded, and such a model assumes an adult of DEFAULT_ADULT_HEIGHT_M.
    height_m: float | None = None
    # The leg the exo and its sensors are worn on (the participant's paretic side, left when none):
    # a right leg's as-worn rows are mirrored into the models' left-leg convention (hardware.sources.leg_side).
    leg_side: LegSide = "left"
    can_interface: str = "virtual"
    can_channel: str = "exostride"
    realtime: bool = True
    server_heartbeat_timeout_s: float = 0.5
    telemetry_batch: int = 4
    # Overrun thresholds of the safety supervisor (hardware.safety.SafetyLimits: the same defaults,
    # bounded below the MCU's command timeout): a tick this late left the set-point unrefreshed for
    # 3 periods; a tick's own work longer than one period.
    max_lateness_s: float = 3 * SAMPLE_PERIOD_S
    max_compute_s: float = SAMPLE_PERIOD_S
    # "Lower assistance when unsure" (hardware.confidence_gain): off by default.
    lower_gain_when_unsure: bool = False
    unsure_strides: int = DEFAULT_UNSURE_STRIDES
    # The assistance profile (hardware.assistance_profile): proportional by default.
    assistance_profile: str = "proportional"
    swing_df_floor_nm: float | None = None
    # Where a loop that loses its server writes ``loop-exit-<session>.json`` (None: nowhere).
    exit_record_dir: str | None = None
    # The actuator (hardware.actuators.base.ActuatorName; "" = the EXOSTRIDE_ACTUATOR setting, else
    # "exostride") and its options (transmission ratio, zero offset, CAN id, AK model: docs/actuators.md).
    actuator: str = ""
    actuator_options: dict[str, Any] = field(default_factory=dict)
    # The assist filter's second-order sections as designed by the server (estimator.runtime.delivery);
    # empty: the loop process designs them itself (and imports scipy.signal for it, ~1.5 s at start).
    assist_filter_sos: tuple[tuple[float, ...], ...] = ()
