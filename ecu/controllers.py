"""The control laws the ECU can run, by name, and how a control task is put together."""

from __future__ import annotations

from collections.abc import Callable

from dbc import position_sensor_characteristics, travel_rad
from ecu.application import ThrottleControlTask
from ecu.calibration import EcuCalibration
from ecu.control import ControlLaw
from ecu.pid import PidCalibration, PidController
from plant_emulator.profiles import ThrottleParameters


def _pid(parameters: ThrottleParameters, calibration: EcuCalibration, period_s: float) -> ControlLaw:
    return PidController(PidCalibration.for_throttle(parameters, calibration.duty_limit_pct), period_s)


CONTROLLERS: dict[str, Callable[[ThrottleParameters, EcuCalibration, float], ControlLaw]] = {"pid": _pid}


def build_control_task(
    controller: str, parameters: ThrottleParameters, period_s: float
) -> ThrottleControlTask:
    """The ECU's control task running ``controller``, calibrated for the throttle ``parameters``."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}")
    calibration = EcuCalibration.for_throttle(parameters, travel_rad())
    tps1, tps2 = position_sensor_characteristics()
    return ThrottleControlTask(
        CONTROLLERS[controller](parameters, calibration, period_s), calibration, tps1, tps2
    )
