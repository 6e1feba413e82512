"""Whether LSL is on for a loop process (``EXOSTRIDE_LSL``) and its bridge; docs/lsl.md."""

from __future__ import annotations

import logging
import os

from hardware.lsl.bridge import LslBridge

LSL_ENV = "EXOSTRIDE_LSL"
MOMENT_ENV = "EXOSTRIDE_LSL_MOMENT"
_ON = {"1", "true", "yes", "on"}
log = logging.getLogger(__name__)


def lsl_enabled() -> bool:
    return os.environ.get(LSL_ENV, "").strip().lower() in _ON


def bridge_from_env(session_id: int, body_mass_kg: float) -> LslBridge | None:
    """The session's LSL bridge where ``EXOSTRIDE_LSL`` is on and pylsl loads; else None (logged)."""
    if not lsl_enabled():
        return None
    try:
        return LslBridge.open(session_id, body_mass_kg, os.environ.get(MOMENT_ENV, "").strip() or None)
    except Exception as exc:  # pylsl missing, liblsl failing: LSL stays off, assistance is unaffected
        log.error("LSL is off for session %s: %s", session_id, exc)
        return None
