"""The control laws the ECU can run, by name, and how a control task is put together."""

from __future__ import annotations

from collections.abc import Callable

from dbc import position_sensor_characteristics, travel_rad
from ecu.application import ThrottleControlTask
from ecu.calibration import TARGET_MARGIN_RAD, EcuCalibration
from ecu.control import ControlLaw
from ecu.fftc import FftcController, FftcSettings
from ecu.fftc_calibration import calibration_path, load_fftc_calibration
from ecu.fftc_fixed import FixedPointFftcController
from ecu.pid import PidCalibration, PidController
from plant_emulator.profiles import ThrottleParameters

ARITHMETIC = ("fixed", "float")
"""FFTC and PDC run in fixed point (the ECU default) or as the float reference; the PID is float."""


def _fftc_settings(
    parameters: ThrottleParameters, calibration: EcuCalibration, compensate: bool
) -> FftcSettings:
    return FftcSettings(
        duty_limit_pct=calibration.duty_limit_pct,
        compensate_faults=compensate,
        resistance_ohm=parameters.resistance_ohm,
        inductance_h=parameters.inductance_h,
        back_emf_v_s_per_rad=parameters.back_emf_v_s_per_rad,
        travel_rad=(
            calibration.target_min_rad - TARGET_MARGIN_RAD,
            calibration.target_max_rad + TARGET_MARGIN_RAD,
        ),
    )


def _fftc_law(
    parameters: ThrottleParameters, calibration: EcuCalibration, period_s: float, arith: str, compensate: bool
) -> ControlLaw:
    fftc = load_fftc_calibration(calibration_path(parameters.name, period_s))
    settings = _fftc_settings(parameters, calibration, compensate)
    if arith == "float":
        return FftcController(fftc, settings)
    tps1, tps2 = position_sensor_characteristics()
    return FixedPointFftcController(fftc, tps1, tps2, settings)


def _fftc(
    parameters: ThrottleParameters, calibration: EcuCalibration, period_s: float, arith: str
) -> ControlLaw:
    return _fftc_law(parameters, calibration, period_s, arith, compensate=True)


def _pdc(
    parameters: ThrottleParameters, calibration: EcuCalibration, period_s: float, arith: str
) -> ControlLaw:
    """The FFTC without its fault compensation: the paper's point of comparison."""
    return _fftc_law(parameters, calibration, period_s, arith, compensate=False)


def _pid(
    parameters: ThrottleParameters, calibration: EcuCalibration, period_s: float, arith: str
) -> ControlLaw:
    return PidController(PidCalibration.for_throttle(parameters, calibration.duty_limit_pct), period_s)


CONTROLLERS: dict[str, Callable[[ThrottleParameters, EcuCalibration, float, str], ControlLaw]] = {
    "pid": _pid,
    "fftc": _fftc,
    "pdc": _pdc,
}


def build_control_task(
    controller: str, parameters: ThrottleParameters, period_s: float, arith: str = "fixed"
) -> ThrottleControlTask:
    """The ECU's control task running ``controller``, calibrated for the throttle ``parameters``."""
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}")
    if arith not in ARITHMETIC:
        raise ValueError(f"unknown arithmetic {arith!r}; expected one of {', '.join(ARITHMETIC)}")
    calibration = EcuCalibration.for_throttle(parameters, travel_rad())
    tps1, tps2 = position_sensor_characteristics()
    law = CONTROLLERS[controller](parameters, calibration, period_s, arith)
    return ThrottleControlTask(law, calibration, tps1, tps2)
