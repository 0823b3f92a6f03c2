"""What the control task's step tells the DTC memory and the data identifiers: which DTCs' tests ran
this period and failed, and the ECU's live values by the names the description's DIDs read.

The control task stays as it is (``ecu.application``: its named checks latch their DTCs, its output
carries the active ones); this module reads its outputs, so the diagnostics sit beside the COM
layer and never inside the control law.
"""

from __future__ import annotations

from collections.abc import Mapping

from etv_hil.ecu.application import EcuInputs, EcuOutputs
from etv_hil.ecu.diagnostics.description import Description


def test_results(description: Description, outputs: EcuOutputs) -> dict[int, bool | None]:
    """DTC number -> failed (True), passed (False) or not run this period (None).

    A check runs (its test completes) per the DTC's ``monitor``: ``always``; ``position`` with a
    valid sensor sample; ``law`` while the law drives the bridge. An actuator fault fails the DTC
    whose ``kinds`` has its ``ActuatorFaultKind`` and passes the other's.
    """
    ran = {
        "always": True,
        "position": outputs.measured_angle_rad is not None,
        "law": outputs.bridge_enabled,
    }
    kind = outputs.estimates.actuator_fault_kind if outputs.estimates is not None else "None"
    results: dict[int, bool | None] = {}
    for dtc in description.dtcs:
        failed = dtc.flag in outputs.dtcs
        if dtc.kinds and failed and kind not in dtc.kinds:
            results[dtc.number] = False  # the fault is of another kind: this kind's test passed
        elif failed or ran[dtc.monitor]:
            # A latched DTC stays failed while the task latches it, whether its check runs or not.
            results[dtc.number] = failed
        else:
            results[dtc.number] = None
    return results


def live_values(
    inputs: EcuInputs,
    outputs: EcuOutputs,
    modes: Mapping[str, int],
    causes: Mapping[str, int],
    deadline_misses: int,
) -> dict[str, float]:
    """The ECU's values after a step, by the ``source`` names of the description's DIDs.
    ``modes`` and ``causes``: the DBC's value tables of OperatingMode and LimpHomeCause."""
    position = inputs.position
    estimates = outputs.estimates
    angle = outputs.measured_angle_rad
    return {
        "angle_rad": angle if angle is not None else float("nan"),
        "target_rad": outputs.target_rad,
        "tps1_counts": position.tps1_counts if position is not None else 0,
        "tps2_counts": position.tps2_counts if position is not None else 0,
        "motor_current_a": position.motor_current_a if position is not None else 0.0,
        "supply_voltage_v": position.supply_voltage_v if position is not None else 0.0,
        "duty_pct": outputs.duty_pct,
        "operating_mode": modes[outputs.mode],
        "limp_home_cause": causes[outputs.limp_home_cause or "None"],
        "fault_estimate_v": estimates.estimated_fault_v if estimates is not None else 0.0,
        "deadline_misses": deadline_misses,
    }
