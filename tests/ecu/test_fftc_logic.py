"""The FFTC's decisions are one code for both of its arithmetics (``ecu.laws.fftc_logic``): the float
law and the integer law, fed the same signals each in its own numbers, take the same branches, and
what they compute on those branches agrees to the integers' resolution."""

from __future__ import annotations

import functools
import math

import pytest
from etv_hil.dbc import position_sensor_characteristics
from etv_hil.ecu.laws import fftc_fixed
from etv_hil.ecu.laws.fftc import FftcController
from etv_hil.ecu.laws.fftc_fixed import MU, FixedPointFftcController, V, W, Z
from etv_hil.ecu.laws.fixed_point import to_fixed, to_float

from tests.conftest import default_calibration

PERIOD_S = 0.001


@functools.cache
def _built() -> tuple[FftcController, FixedPointFftcController]:
    calibration = default_calibration()
    tps1, tps2 = position_sensor_characteristics()
    return FftcController(calibration), FixedPointFftcController(calibration, tps1, tps2)


def _laws() -> tuple[FftcController, FixedPointFftcController]:
    """Both laws on the shipped calibration, reset (a reset forgets all their state)."""
    floating, fixed = _built()
    floating.reset(0.5)
    fixed.reset(0.5)
    return floating, fixed


def test_both_laws_share_each_decision_part_and_none_of_its_state():
    floating, fixed = _laws()
    for part in ("target", "friction", "faults", "backlash"):
        assert type(getattr(floating, part)) is type(getattr(fixed, part)), part
        assert getattr(floating, part) is not getattr(fixed, part)


@pytest.mark.parametrize(
    ("fault", "kind", "effectiveness"),
    [
        (lambda u: 0.6, "Additive", 1.0),
        (lambda u: (1.0 - 1.0 / 0.7) * u, "Effectiveness", 0.7),  # f = (1 - 1/eta) u_n
    ],
    ids=["additive", "loss-of-effectiveness"],
)
def test_both_arithmetics_tell_the_same_fault_kind_at_the_same_period(fault, kind, effectiveness):
    floating, fixed = _laws()
    verdicts: dict[str, list[tuple[int, str]]] = {"float": [], "fixed": []}
    for k in range(1500):
        demand_v = 2.0 * math.sin(2 * math.pi * 2.0 * k * PERIOD_S)
        floating.faults.update(True, demand_v, fault(demand_v))
        fixed.faults.update(True, to_fixed(demand_v, V), to_fixed(fault(demand_v), V))
        for name, law in (("float", floating), ("fixed", fixed)):
            if not verdicts[name] or verdicts[name][-1][1] != law.fault_kind:
                verdicts[name].append((k, law.fault_kind))
    assert [kind for _, kind in verdicts["float"]] == ["Undetermined", kind]
    assert [kind for _, kind in verdicts["fixed"]] == ["Undetermined", kind]
    float_period, fixed_period = verdicts["float"][1][0], verdicts["fixed"][1][0]
    assert abs(float_period - fixed_period) <= 1
    assert floating.effectiveness == pytest.approx(effectiveness, abs=2e-3)
    assert to_float(fixed.effectiveness, MU) == pytest.approx(floating.effectiveness, abs=1e-5)


def test_both_arithmetics_break_a_stuck_plate_away_and_hold_it_again_on_the_same_periods():
    floating, fixed = _laws()
    deadband = floating.settings.hold_deadband_rad
    target_rad = 0.2
    # stuck 3 deadbands short of the target, then moved to within a quarter of it
    angles = [target_rad - 3 * deadband] * 120 + [target_rad - 0.25 * deadband] * 20
    trace: dict[str, list[tuple[bool, float]]] = {"float": [], "fixed": []}
    for angle in angles:
        floating.friction.update(target_rad, 0.0, [target_rad, 0.0], [angle, 0.0], 0.05, False)
        z_t, z = to_fixed(target_rad, Z), to_fixed(angle, Z)
        fixed.friction.update(z_t, 0, [z_t, 0], [z, 0], to_fixed(0.05, V), False)
        trace["float"].append((floating.friction.breaking_away, floating.friction.compensation))
        trace["fixed"].append((fixed.friction.breaking_away, to_float(fixed.friction.compensation, V)))
    assert [away for away, _ in trace["float"]] == [away for away, _ in trace["fixed"]]
    away = [a for a, _ in trace["float"]]
    assert not away[0] and any(away[:120]) and not away[-1]
    pushes = [(f, x) for (_, f), (_, x) in zip(trace["float"], trace["fixed"], strict=True)]
    # the ramp's step is 1e-8 V coarser in Q24: over 120 periods the push is 1.2e-6 V apart
    assert all(f == pytest.approx(x, abs=1e-5) for f, x in pushes)
    assert (
        max(abs(f) for f, _ in pushes) > floating.constants.coulomb_v
    )  # it ramped beyond the Coulomb voltage


def test_both_arithmetics_follow_a_ramp_and_take_a_jump_for_a_step():
    floating, fixed = _laws()
    frames = [0.3 + 0.005 * n for n in range(8)] + [0.9] * 4  # 0.5 rad/s in 10 ms frames, then a step
    speeds: dict[str, list[float]] = {"float": [], "fixed": []}
    for setpoint in frames:
        for k in range(10):
            _, speed, _ = floating.target.update(setpoint, k == 0)
            speeds["float"].append(speed)
            _, speed_raw, _ = fixed.target.update(to_fixed(setpoint, Z), k == 0)
            speeds["fixed"].append(to_float(speed_raw, W))
    assert [s == 0 for s in speeds["float"]] == [s == 0 for s in speeds["fixed"]]
    assert max(speeds["float"]) == pytest.approx(0.5, rel=1e-6)
    assert all(f == pytest.approx(x, abs=1e-5) for f, x in zip(speeds["float"], speeds["fixed"], strict=True))
    assert speeds["float"][-1] == 0.0  # the step is slewed to, not extrapolated


def test_both_arithmetics_cross_the_backlash_after_a_current_reversal_for_the_same_periods():
    floating, fixed = _laws()
    crossing: dict[str, list[bool]] = {"float": [], "fixed": []}
    for current_a in [1.0] * 5 + [-1.0] * 200:
        floating.backlash.on_current(current_a)
        floating.backlash.speed(current_a)
        fixed.backlash.on_current(to_fixed(current_a, fftc_fixed.I))
        fixed.backlash.speed(to_fixed(current_a, fftc_fixed.I))
        crossing["float"].append(floating.backlash.crossing)
        crossing["fixed"].append(fixed.backlash.crossing)
    assert crossing["float"] == crossing["fixed"]
    assert crossing["float"][5] and not crossing["float"][-1]
