"""The dashboard's words for the loop's vocabularies, keyed by the enums of ``hardware.channel``.

Loop states, fault codes and sources are spelled once, in ``hardware/channel.py``; what a clinician
reads for each (a state badge, a fault's headline and explanation, a source's label and hint) is
here, one dict per vocabulary, each total over its enum (tests/server/test_vocabulary.py). The
dashboard reads both through ``GET /api/vocabulary`` (webui/js/vocabulary.js), so that it cannot
drift from the loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import get_args

from hardware.channel import FaultCode, LoopState, SourceName
from server.schemas import ENDED_STATUSES, SessionStatus

# The live view's state badge.
LOOP_STATE_LABELS: dict[LoopState, str] = {
    LoopState.STOPPED: "STOPPED",
    LoopState.DISARMED: "DISARMED · zero torque",
    LoopState.ARMED: "ARMED · assisting",
    LoopState.FAULTED: "FAULTED · zero torque, latched",
    LoopState.PAUSED: "PAUSED · zero torque",
}
# The badge while armed with the gain ramping to zero after a Pause (Telemetry.pausing).
PAUSING_LABEL = "ARMED · pausing, ramping to zero"

# What stopped the torque, in the clinic's words: the health strip's "… — torque stopped".
FAULT_HEADLINES: dict[FaultCode, str] = {
    FaultCode.SENSOR_STALE: "Sensor signal lost",
    FaultCode.SENSOR_NAN: "Sensor signal lost",
    FaultCode.SENSOR_OUT_OF_RANGE: "Sensor signal lost",
    FaultCode.SENSOR_ERROR: "Sensor signal lost",
    FaultCode.SOURCE_ENDED: "Recorded trial ended",
    FaultCode.ESTIMATE_NAN: "Torque estimate unreliable",
    FaultCode.ESTIMATE_OUT_OF_RANGE: "Torque estimate unreliable",
    FaultCode.LOOP_OVERRUN: "Controller ran late",
    FaultCode.CAN_SEND_FAILED: "Exo communication problem",
    FaultCode.CAN_BUS_ERROR: "Exo communication problem",
    FaultCode.MCU_TIMEOUT: "Exo communication problem",
    FaultCode.MCU_FAULT: "Exo communication problem",
    FaultCode.SERVER_LOST: "Controller lost the server",
    FaultCode.DASHBOARD_LOST: "Tablet connection lost",
    FaultCode.ESTOP: "E-stop pressed",
}
# For the fault banner: what happened, in the clinic's words, and what to check before RE-ARM.
FAULT_EXPLANATIONS: dict[FaultCode, str] = {
    FaultCode.SENSOR_STALE: "A sensor stopped delivering samples, so torque was zeroed. "
    "Before RE-ARM: check the sensor cables and that every sensor is switched on and strapped on.",
    FaultCode.SENSOR_NAN: "A sensor delivered invalid (NaN) values, so torque was zeroed. "
    "Before RE-ARM: check the sensor cables and that no sensor has come loose.",
    FaultCode.SENSOR_OUT_OF_RANGE: "A sensor value went beyond what a walking leg produces (a knocked or loose "
    "sensor), so torque was zeroed. Before RE-ARM: check that every sensor sits firmly in its strap.",
    FaultCode.SENSOR_ERROR: "A sensor driver reported an error while reading, so torque was zeroed. "
    "Before RE-ARM: check the sensor cables and their plugs.",
    FaultCode.SOURCE_ENDED: "The replayed trial ran out: the session is complete. Nothing to re-arm; start a new "
    "session to go on.",
    FaultCode.ESTIMATE_NAN: "The torque estimate was invalid (NaN), so torque was zeroed. "
    "Before RE-ARM: check the sensor straps and cables; if it happens again, stop the session.",
    FaultCode.ESTIMATE_OUT_OF_RANGE: "The torque estimate went out of range (an unusual movement or a shifted "
    "sensor), so torque was zeroed. Before RE-ARM: check the sensor straps and that the participant walks steadily.",
    FaultCode.LOOP_OVERRUN: "The control computer fell behind its 10 ms rhythm, so torque was zeroed; this happens "
    "mostly in the first seconds of a session, while the computer is still busy starting. Before RE-ARM: wait until "
    "the health strip reads normally again; if it repeats, close other programs on the control computer.",
    FaultCode.CAN_SEND_FAILED: "Commands could not be sent to the exo over its cable (CAN bus), so torque was "
    "zeroed. Before RE-ARM: check the exo's cable, its plugs and its power.",
    FaultCode.CAN_BUS_ERROR: "The exo's cable connection (CAN bus) reported an error, so torque was zeroed. "
    "Before RE-ARM: check the exo's cable, its plugs and its power.",
    FaultCode.MCU_TIMEOUT: "The exo controller stopped reporting its status, so torque was zeroed. "
    "Before RE-ARM: check the exo's power and its cable.",
    FaultCode.MCU_FAULT: "The exo controller reported a fault (for example too much torque), so it zeroed the "
    "torque itself. Before RE-ARM: check the participant, the straps, and that the ankle moves freely.",
    FaultCode.SERVER_LOST: "The control loop lost contact with the server, so torque was zeroed. "
    "Before RE-ARM: check that the top bar reads Server online.",
    FaultCode.DASHBOARD_LOST: "The tablet in control stopped reaching the server (asleep, closed, or out of "
    "Wi-Fi) for longer than the dashboard timeout, so the server zeroed the torque by itself. Nobody pressed the "
    "e-stop. Before RE-ARM: check the tablet's Wi-Fi and keep this page open and in front.",
    FaultCode.ESTOP: "The e-stop was pressed. Torque was zeroed at once and stays latched. "
    "Before RE-ARM: make sure the reason for the stop is resolved.",
}
# For a code the dashboard has no words for (never expected: every FaultCode has them).
GENERIC_FAULT_HEADLINE = "Safety stop"
GENERIC_FAULT_EXPLANATION = "The safety supervisor latched a fault."
# The fault banner's advice, whatever the code.
REARM_ADVICE = (
    "Torque is zero. Check the participant, the straps and the device; resolve the cause; then press RE-ARM "
    "(needs control of the session). Use the hardware e-stop if anything is unsafe."
)


@dataclass(frozen=True)
class SourceText:
    """A source as the setup page offers it: a short label and a one-line hint."""

    label: str
    hint: str


SOURCE_TEXTS: dict[SourceName, SourceText] = {
    SourceName.SIMULATED: SourceText("Simulated participant", "A simulated walker and exo on a virtual CAN bus."),
    SourceName.REPLAY: SourceText("Replay a trial file", "Streams a recorded trial file from the server's disk."),
    SourceName.HARDWARE: SourceText("Hardware", "The real exo on the configured CAN bus and the Xsens IMUs."),
}

# A session's lifecycle (server.schemas): every status, and whether it is an ended one.
SESSION_STATUSES: tuple[str, ...] = get_args(SessionStatus)
SESSION_ENDED: dict[str, bool] = {s: s in ENDED_STATUSES for s in SESSION_STATUSES}
