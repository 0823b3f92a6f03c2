"""The FFTC's current-based fault observer, its friction handling, its target feed-forward and the
loss-of-effectiveness path (issue 10), each on a short lockstep run or on the law alone."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from etv_hil.dbc import position_sensor_characteristics
from etv_hil.ecu.calibration import CalibrationError, content_hash, load_calibration, shipped_calibration
from etv_hil.ecu.laws.fftc import EffectivenessFit
from etv_hil.ecu.laws.fftc_fixed import FixedPointFftcController
from etv_hil.ecu.laws.fftc_logic import FloatNumbers, TargetPredictor
from etv_hil.ecu.model import lmi
from etv_hil.ecu.model.ts_model import C_ELECTRICAL, C_MECHANICAL
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.testbench.scenario import parse_scenario

from tests.conftest import default_calibration

FAULT_ACCOMMODATED = 2
KINDS = {"None": 0, "Additive": 1, "Effectiveness": 2, "Undetermined": 3}


def _scenario(reference: str, duration_s: float, extra: str = "", initial_rad: float = 0.5) -> str:
    return (
        f'name = "t"\nduration_s = {duration_s}\nseed = 3\n[reference]\n{reference}\n'
        f'[plant]\nprofile = "loh2013"\ninitial_angle_rad = {initial_rad}\n[controller]\nname = "fftc"\n'
        + extra
    )


def _run(tmp_path, text: str, controller: str = "fftc", arith: str = "fixed"):
    scenario = parse_scenario(text, "t.toml")
    return run_in_process(scenario, tmp_path / controller, controller=controller, arith=arith, figures=False)


@pytest.mark.parametrize(("profile", "period_s"), [("loh2013", 0.001), ("griffiths2002", 0.002)])
def test_both_observers_of_the_cascade_are_certified_and_stay_so_quantised(profile, period_s):
    calibration = load_calibration(shipped_calibration(profile, period_s))
    section = calibration.fftc.document
    for name, gains, c in (
        ("mechanical_observer", calibration.fftc.mechanical, C_MECHANICAL),
        ("electrical_observer", calibration.fftc.electrical, C_ELECTRICAL),
    ):
        part = section[name]
        check = lmi.observer_certificate(
            gains.a, c, gains.gains, np.asarray(part["P"]), part["center"], part["radius"]
        )
        assert check.min_eigenvalue > 0 and max(check.vertex_spectral_radii) < 1, name
    tps1, tps2 = position_sensor_characteristics()
    quantised = FixedPointFftcController(calibration, tps1, tps2).recertify()
    for loop in ("mechanical", "electrical"):
        assert quantised[f"{loop}_min_eigenvalue"] > 0 and quantised[f"{loop}_max_spectral_radius"] < 1


def test_the_ecu_refuses_an_observer_that_is_not_of_its_throttle(tmp_path):
    document = json.loads(shipped_calibration("loh2013", 0.001).read_text())
    document["fftc"]["electrical_observer"]["A"][0][0][0] *= 1.01  # another armature's decay
    document["sha256"] = content_hash(document)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(document))
    with pytest.raises(CalibrationError, match=r"fftc\.electrical_observer: rule 1 is not the model"):
        load_calibration(path)


@pytest.mark.slow
def test_the_fault_estimate_is_the_fault_not_the_friction_that_holds_the_plate(tmp_path):
    """A hold on the stiction plant with a 1.0 V fault inside the break-away band (1.1 V): the
    current-based estimate reads the fault; the paper's angle-only observer reads the friction."""
    text = _scenario(
        'kind = "step"\ninitial_rad = 0.5\nfinal_rad = 0.9\ntime_s = 0.1',
        1.6,
        '[[faults]]\nkind = "actuator_voltage"\nstart_s = 0.8\nvalue = 1.0\n',
    )
    current = _run(tmp_path, text, "fftc")
    paper = _run(tmp_path, text, "fftc-paper")
    assert current.metrics["fault_estimate_error_v_max"] < 0.1
    assert paper.metrics["fault_estimate_error_v_max"] > 0.3
    (delay,) = current.metrics["detection_delay_s"]
    assert delay is not None and delay <= 0.005 + 1e-9  # ECU_Status goes out at once on the detection
    assert current.metrics["false_detections"] == 0


@pytest.mark.slow
def test_holds_settle_within_a_quarter_degree_on_the_stiction_plant(tmp_path):
    text = _scenario(
        'kind = "points"\ninterpolation = "hold"\npoints = [[0.0, 0.5], [0.1, 1.1], [0.7, 0.45], [1.3, 0.6]]',
        1.9,
    )
    result = _run(tmp_path, text)
    steps = result.metrics["steps"]
    assert len(steps) == 3
    assert all(step["steady_state_error_rad"] < math.radians(0.25) for step in steps)
    assert all(step["overshoot_rad"] < math.radians(0.5) for step in steps)


@pytest.mark.slow
def test_a_ramp_is_followed_without_the_lag_a_pid_has(tmp_path):
    text = _scenario(
        'kind = "ramp"\nstart_rad = 0.3\nend_rad = 1.1\nstart_s = 0.2\nend_s = 1.8', 2.0, initial_rad=0.3
    )
    fftc = _run(tmp_path, text, "fftc")
    pid = _run(tmp_path, text, "pid", "float")
    assert fftc.metrics["rms_error_rad"] < pid.metrics["rms_error_rad"]
    assert fftc.metrics["rms_error_rad"] < math.radians(0.2)


@pytest.mark.slow
def test_a_slow_ramp_crosses_the_limp_home_contact_both_ways_without_hanging_on_it(tmp_path):
    """0.18 rad/s from below th0 (0.113 rad) to 0.5 rad and back. Without the contact's correction
    the plate hung at th0 for 200 ms while the observer's disturbance estimate wound up to push it
    through (RMS 0.129 deg against the PID's 0.091)."""
    text = _scenario(
        'kind = "points"\n'
        "points = [[0.0, 0.05], [0.3, 0.05], [2.8, 0.5], [3.2, 0.5], [5.7, 0.05], [6.0, 0.05]]",
        6.0,
        initial_rad=0.05,
    )
    fftc = _run(tmp_path, text, "fftc")
    pid = _run(tmp_path, text, "pid", "float")
    assert fftc.metrics["rms_error_rad"] < pid.metrics["rms_error_rad"]
    table = fftc.table
    t, angle, request = table["time_s"], table["true_angle_rad"], table["reference_rad"]
    theta0 = default_calibration().throttle.limp_home_angle_rad

    def crossing(signal: np.ndarray, rising: bool) -> float:
        """When ``signal`` passes 2 mrad beyond th0, upwards in the first half, downwards after."""
        half = t < 3.0 if rising else t > 3.0
        beyond = signal[half] > theta0 + 0.002 if rising else signal[half] < theta0 - 0.002
        return float(t[half][np.argmax(beyond)])

    lag_up = crossing(angle, True) - crossing(request, True)
    lag_down = crossing(angle, False) - crossing(request, False)
    assert 0.0 <= lag_up < 0.05 and 0.0 <= lag_down < 0.05
    assert abs(angle[-1] - request[-1]) < math.radians(0.25)


def test_the_preload_correction_is_the_contacts_mean_over_the_plates_path():
    model = default_calibration().fftc.model
    w = model.preload_contact_rad
    for z, travel in ((-0.02, 0.03), (0.001, 0.004), (0.01, -0.015), (-0.002, 0.0005)):
        path = np.linspace(z, z + travel, 200001)
        mean = np.clip(path / w, -1.0, 1.0).mean()
        assert model.preload_contact_share(z, travel) == pytest.approx(mean, abs=1e-5)
    # Beyond the contact on both sides of the period, the model's arctan is topped up to the full preload.
    full = model.preload_voltage_v
    smoothed = 2 / math.pi * math.atan(model.varpi_angle * 0.05)
    assert model.preload_correction_v(0.05) == pytest.approx(full * (1 - smoothed))
    assert model.preload_correction_v(0.0) == 0.0


def test_the_back_emf_share_makes_the_zoh_armature_exact_for_a_speed_linear_in_time():
    from etv_hil.ecu.model.ts_model import back_emf_speed_share, electrical_model

    throttle = default_calibration().throttle
    r, ind, k = throttle.resistance_ohm, throttle.inductance_h, throttle.back_emf_v_s_per_rad
    for period in (0.001, 0.002):
        w0, w1, u, i0 = 2.0, 6.8, 10.8, 5.0
        steps = 20000
        h = period / steps
        i = i0
        for n in range(steps):  # the armature integrated finely under the ramping back-EMF
            w = w0 + (w1 - w0) * (n + 0.5) / steps
            i += h * (u - r * i - k * w) / ind
        a, b = electrical_model(throttle, period)
        share = back_emf_speed_share(throttle, period)
        zoh = a[0, 0] * i0 + b[0, 0] * (u - k * (w0 + share * (w1 - w0)))
        naive = a[0, 0] * i0 + b[0, 0] * (u - k * w0)
        assert zoh == pytest.approx(i, abs=1e-4) and abs(naive - i) > 100 * abs(zoh - i)


def test_the_target_predictor_extrapolates_a_ramp_but_not_a_step():
    period = 0.001
    predictor = TargetPredictor(FloatNumbers(period), step_speed=10.0, max_steps=20)
    outputs = []
    for k in range(60):  # a ramp of 1 rad/s in 10 ms frames
        outputs.append(predictor.update(0.3 + 0.01 * (k // 10), k % 10 == 0))
    position, speed, _ = outputs[-1]
    assert speed == pytest.approx(1.0) and position == pytest.approx(0.3 + 0.059, abs=1e-9)
    step = TargetPredictor(FloatNumbers(period), 10.0, 20)
    values = [step.update(0.5 if k < 10 else 0.53, k % 10 == 0) for k in range(30)]
    # A single jump of 0.03 rad is a small step, not the start of a ramp: nothing is extrapolated.
    assert all(v[1] == 0.0 for v in values) and values[-1][0] == pytest.approx(0.53)


def test_the_fit_tells_a_gain_from_an_offset():
    gain, offset = EffectivenessFit(0.001, 0.5), EffectivenessFit(0.001, 0.5)
    rng = np.random.default_rng(4)
    for k in range(2000):
        demand = 3.0 + 2.5 * math.sin(k / 60)
        gain.update(demand, (1 - 1 / 0.6) * demand + rng.normal(0, 0.02))  # 40 % lost
        offset.update(demand, -1.2 + rng.normal(0, 0.02))
    assert 1 / (1 - gain.slope()) == pytest.approx(0.6, abs=0.01) and gain.explained() > 0.95
    assert abs(offset.slope()) < 0.01 and offset.explained() < 0.1


@pytest.mark.slow
def test_a_loss_of_effectiveness_is_identified_compensated_and_never_called_additive(tmp_path):
    text = _scenario(
        'kind = "square"\nlow_rad = 0.3\nhigh_rad = 1.2\nfrequency_hz = 1.5',
        2.0,
        '[[faults]]\nkind = "actuator_effectiveness"\nstart_s = 0.1\nvalue = 0.4\n',
        initial_rad=0.3,
    )
    fftc = _run(tmp_path, text, "fftc")
    pdc = _run(tmp_path, text, "pdc")
    pid = _run(tmp_path, text, "pid")
    table, metrics = fftc.table, fftc.metrics
    detected = (table["mode"] == FAULT_ACCOMMODATED) & (table["time_s"] > 0.1)
    kinds = table["fault_kind"][detected]
    assert (kinds == KINDS["Effectiveness"]).mean() > 0.8 and not (kinds == KINDS["Additive"]).any()
    assert metrics["wrong_kind_reports"] == 0.0 and metrics["false_detections"] == 0
    late = table["time_s"] > 1.0
    assert np.nanmedian(table["est_effectiveness"][late]) == pytest.approx(0.6, abs=0.08)
    assert metrics["fault_estimate_error_v_max"] < 0.3
    # Compensated, every hold settles; the same law uncompensated (PDC) stays off by the lost share.
    # In the slews the reference model plans with the reduced authority: it stays within 1 % of the
    # uncompensated PDC's RMS (which over-promises, and its saturated loop slews bang-bang).
    settled = [step["steady_state_error_rad"] for step in metrics["steps"]]
    uncompensated = [step["steady_state_error_rad"] for step in pdc.metrics["steps"]]
    assert max(settled) < math.radians(0.25) < max(uncompensated)
    assert metrics["rms_error_rad"] <= pid.metrics["rms_error_rad"]
    assert metrics["rms_error_rad"] < 1.01 * pdc.metrics["rms_error_rad"]


@pytest.mark.slow
def test_the_status_frame_is_sent_at_once_when_the_mode_changes(tmp_path):
    import can
    from etv_hil.dbc import load_database

    text = _scenario(
        'kind = "step"\ninitial_rad = 0.5\nfinal_rad = 0.5\ntime_s = 0.0',
        0.4,
        '[[faults]]\nkind = "actuator_voltage"\nstart_s = 0.2\nvalue = 2.0\n',
    )
    result = _run(tmp_path, text)
    status_id = load_database().get_message_by_name("ECU_Status").frame_id
    with can.BLFReader(str(result.folder / "can.blf")) as log:
        statuses = sum(1 for frame in log if frame.arbitration_id == status_id)
    # 40 cyclic frames in 0.4 s, and one more sent at the detection instant
    assert statuses == 41
    (delay,) = result.metrics["detection_delay_s"]
    assert delay is not None and delay <= 0.005 + 1e-9


@pytest.mark.slow
def test_fixed_point_and_float_agree_on_the_same_inputs_with_the_new_observer(tmp_path):
    from etv_hil.tools.runs.experiment import replay_duty_difference_pct

    text = _scenario(
        'kind = "square"\nlow_rad = 0.3\nhigh_rad = 1.2\nfrequency_hz = 2.0',
        1.0,
        '[[faults]]\nkind = "actuator_voltage"\nstart_s = 0.3\nvalue = -1.5\n',
        initial_rad=0.3,
    )
    run = _run(tmp_path, text)
    assert replay_duty_difference_pct(run.table, default_calibration(), "fftc") < 0.5
