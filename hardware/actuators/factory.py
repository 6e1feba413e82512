"""Building the configured actuator (``LoopConfig.actuator``, ``EXOSTRIDE_ACTUATOR``) and, in the
simulated world, its simulated device on the same virtual bus.

``actuator_options`` (docs/actuators.md): ``ratio``, ``zero_offset_deg``, ``sign`` (the transmission),
``can_id``, ``limit_nm`` (host clamp at the ankle), ``watchdog_s`` (moteus), ``model`` (AK: AK80-9,
AK10-9). The moteus package is imported only when moteus is chosen (optional extra ``actuators``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can

from hardware.actuators.base import DEFAULT_HOST_LIMIT_NM, ActuatorName, HostGuardedActuator, Transmission
from hardware.actuators.sim_base import SimulatedDriver

ACTUATOR_ENV = "EXOSTRIDE_ACTUATOR"
ACTUATOR_OPTIONS_ENV = "EXOSTRIDE_ACTUATOR_OPTIONS"
# Defaults of the simulated exos: reductions that give each driver the ExoStride exo's ~45 Nm.
DEFAULT_RATIO: dict[ActuatorName, float] = {ActuatorName.MOTEUS: 12.0, ActuatorName.AK: 2.5}
_OPTIONS = frozenset({"ratio", "zero_offset_deg", "sign", "can_id", "limit_nm", "watchdog_s", "model"})


def resolve_actuator(name: str) -> ActuatorName:
    """``name``, else the ``EXOSTRIDE_ACTUATOR`` setting, else the ExoStride MCU; refuses unknown names."""
    chosen = name or os.environ.get(ACTUATOR_ENV, "") or ActuatorName.EXOSTRIDE
    try:
        return ActuatorName(chosen)
    except ValueError:
        known = ", ".join(str(n) for n in ActuatorName)
        raise ValueError(f"actuator must be one of {known}, got {chosen!r}") from None


def resolve_actuator_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """``options``, else the JSON object in ``EXOSTRIDE_ACTUATOR_OPTIONS`` (e.g. ``{"ratio": 12}``), else none."""
    if options:
        return dict(options)
    text = os.environ.get(ACTUATOR_OPTIONS_ENV, "").strip()
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{ACTUATOR_OPTIONS_ENV} is not JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"{ACTUATOR_OPTIONS_ENV} must be a JSON object, got {text!r}")
    return value


def transmission_of(name: ActuatorName, options: Mapping[str, Any]) -> Transmission:
    return Transmission(
        ratio=float(options.get("ratio", DEFAULT_RATIO.get(name, 1.0))),
        zero_offset_deg=float(options.get("zero_offset_deg", 0.0)),
        sign=float(options.get("sign", 1.0)),
    )


def validate_actuator_options(name: ActuatorName, options: Mapping[str, Any]) -> None:
    unknown = set(options) - _OPTIONS
    if unknown:
        raise ValueError(f"unknown actuator_options {sorted(unknown)}; known: {sorted(_OPTIONS)}")
    transmission_of(name, options)
    if name == ActuatorName.AK:
        from hardware.actuators.ak_driver import AK_MODELS

        if str(options.get("model", "AK80-9")) not in AK_MODELS:
            raise ValueError(f"actuator_options['model'] must be one of {list(AK_MODELS)}")


@dataclass
class BuiltActuator:
    actuator: HostGuardedActuator
    device: SimulatedDriver | None
    torque_of: Callable[[can.Message], float | None]  # the set-point a frame on the wire carries


def build_host_guarded(
    name: ActuatorName,
    options: Mapping[str, Any],
    host_bus: can.BusABC,
    clock: Callable[[], float],
    device_bus: can.BusABC | None,
    seed: int = 0,
) -> BuiltActuator:
    """moteus or AK on ``host_bus``; with ``device_bus``, its simulated device there."""
    transmission = transmission_of(name, options)
    can_id = int(options.get("can_id", 1))
    limit_nm = float(options.get("limit_nm", DEFAULT_HOST_LIMIT_NM))
    device: SimulatedDriver | None = None
    if name == ActuatorName.MOTEUS:
        from hardware.actuators.moteus_driver import MoteusActuator, torque_in_frame

        watchdog_s = float(options.get("watchdog_s", 0.05))
        actuator: HostGuardedActuator = MoteusActuator(host_bus, clock, transmission, can_id, limit_nm, watchdog_s)
        if device_bus is not None:
            from hardware.actuators.moteus_sim import SimulatedMoteus

            device = SimulatedMoteus(device_bus, transmission, can_id, seed)
        return BuiltActuator(actuator, device, torque_in_frame)
    if name == ActuatorName.AK:
        from hardware.actuators.ak_driver import AkMitActuator
        from hardware.actuators.ak_sim import SimulatedAk

        model = str(options.get("model", "AK80-9"))
        ak = AkMitActuator(host_bus, clock, transmission, model, can_id, limit_nm)
        if device_bus is not None:
            device = SimulatedAk(device_bus, transmission, model, can_id, seed)
        return BuiltActuator(ak, device, ak.torque_in_frame)
    raise ValueError(f"{name} is not a host-guarded actuator")
