"""Real-time precedence for the loop process: SCHED_FIFO where permitted, else nice -10, else nothing."""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)

RT_PRIORITY_ENV = "EXOSTRIDE_RT_PRIORITY"
DEFAULT_RT_PRIORITY = 50
LOOP_NICENESS = -10  # the fallback: outrank the web server and its viewers under the normal scheduler


def _requested_rt_priority() -> int:
    text = os.environ.get(RT_PRIORITY_ENV, "")
    try:
        return int(text) if text.strip() else DEFAULT_RT_PRIORITY
    except ValueError:
        log.warning("%s=%r is not an integer; using %d", RT_PRIORITY_ENV, text, DEFAULT_RT_PRIORITY)
        return DEFAULT_RT_PRIORITY


def enable_realtime_priority() -> str:
    """Give this process's thread (and the threads it starts later) precedence for the CPU.

    SCHED_FIFO at ``EXOSTRIDE_RT_PRIORITY`` (default 50) where permitted (root or CAP_SYS_NICE; Linux
    throttles real-time threads at 95 % of a core, so a runaway loop cannot lock the machine), as a
    control loop on a Raspberry Pi with PREEMPT_RT would run; else nice -10 where permitted; else
    nothing. ``EXOSTRIDE_RT_PRIORITY=0`` turns it off. Returns and logs what it got:
    ``"SCHED_FIFO 50"``, ``"nice -10"`` or ``"normal"``."""
    priority = _requested_rt_priority()
    if priority <= 0:
        got = "normal"
        log.info("loop process %d: real-time priority off (%s=%d)", os.getpid(), RT_PRIORITY_ENV, priority)
        return got
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got = f"SCHED_FIFO {priority}"
    except (AttributeError, PermissionError, OSError) as fifo_exc:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, LOOP_NICENESS)
            got = f"nice {LOOP_NICENESS}"
        except (AttributeError, PermissionError, OSError) as nice_exc:
            got = "normal"
            log.info(
                "loop process %d: no SCHED_FIFO (%s), no nice %d (%s)", os.getpid(), fifo_exc, LOOP_NICENESS, nice_exc
            )
    log.info("loop process %d scheduling: %s", os.getpid(), got)
    return got
