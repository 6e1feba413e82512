"""python-can buses from configuration: ``virtual`` for the simulated world and tests, any other
python-can interface (``socketcan``, ``pcan``, ``kvaser``, ...) for the real exo."""

from __future__ import annotations

from typing import Any

import can

SUPPORTED_INTERFACES: frozenset[str] = frozenset(can.VALID_INTERFACES)


def open_bus(interface: str = "virtual", channel: str = "exostride", **options: Any) -> can.BusABC:
    """Open one bus; ``options`` go to the python-can interface (e.g. ``bitrate=1_000_000``)."""
    if interface not in SUPPORTED_INTERFACES:
        raise ValueError(
            f"unknown CAN interface {interface!r}; python-can knows: {', '.join(sorted(SUPPORTED_INTERFACES))}"
        )
    if interface == "virtual":
        options.setdefault("receive_own_messages", False)
    try:
        return can.Bus(interface=interface, channel=channel, **options)
    except (can.CanError, OSError, ImportError) as exc:
        raise can.CanInitializationError(f"cannot open CAN bus {interface}:{channel}: {exc}") from exc
