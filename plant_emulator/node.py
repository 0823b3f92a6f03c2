"""The throttle body's CAN node: ECU commands in, sensor and ground-truth frames out.

In lockstep the plant advances one control period per valid ``ECU_Command`` frame. Its watchdog is
the COM deadline of ``ECU_Command`` (``RxTimeoutCycles`` in the DBC): without a valid command for
that long, or before the first one, the H-bridge is off and the return spring drives the plate.
"""

from __future__ import annotations

import can
from etv_hil.dbc.com import Com
from etv_hil.plant_emulator.emulator import ThrottleEmulator
from etv_hil.plant_emulator.faults import ActiveFaults

NODE_NAME = "ThrottleBody"


TRUTH_MESSAGES = ("TB_Truth", "TB_FaultTruth")
"""The frames of the plant's ground truth; each fault kind names its signals in them
(``PlantFault.truth_flag``, ``truth_value``)."""


class PlantNode:
    def __init__(self, emulator: ThrottleEmulator, com: Com | None = None) -> None:
        self.emulator = emulator
        self.com = com or Com(NODE_NAME, emulator.period_s)
        self._truth_signals = {
            name: set(self.com.database.get_message_by_name(name).signal_tree) for name in TRUTH_MESSAGES
        }
        self._truth_cache: dict[tuple[object, ...], dict[str, float]] = {}

    def _truth_of_faults(self, message: str, faults: ActiveFaults) -> dict[str, float]:
        """The faults' truth flags and values that ``message`` carries (kept for each combination
        of active faults: they change at a fault's edges only, the frames go out every period)."""
        key = (message, *faults.values.items())
        truth = self._truth_cache.get(key)
        if truth is None:
            signals = self._truth_signals[message]
            every = faults.truth_flags() | faults.truth_values()
            truth = self._truth_cache[key] = {name: v for name, v in every.items() if name in signals}
        return truth

    @property
    def step_index(self) -> int:
        return self.emulator.step_index

    @property
    def finished(self) -> bool:
        return False

    def start(self) -> list[can.Message]:
        return self.publish()

    def on_frame(self, frame: can.Message) -> bool:
        name = self.com.receive(frame, self.step_index)
        if name == "Bench_FaultInject":
            signals = self.com.rx[name].signals
            assert signals is not None
            self.emulator.faults.command(
                int(signals["FaultKind"]), bool(signals["FaultActive"]), signals["FaultValue"]
            )
        return name == "ECU_Command"

    def ready(self) -> bool:
        return self.com.is_fresh("ECU_Command")

    def _command(self) -> tuple[float, bool]:
        command = self.com.latest("ECU_Command", self.step_index)
        if command is None:
            return 0.0, False
        return command["DutyCycle"], bool(command["HBridgeEnable"])

    def step(self) -> list[can.Message]:
        self.com.take_fresh("ECU_Command")
        self.emulator.advance(*self._command())
        return self.publish()

    def statistics(self) -> dict[str, object]:
        return self.com.statistics()

    def skip(self, periods: int) -> None:
        for _ in range(periods):
            self.emulator.sample()
            self.emulator.advance(*self._command())

    def publish(self) -> list[can.Message]:
        """The sensor and ground-truth frames of the current period."""
        readings, truth = self.emulator.sample()
        frames = [
            self.com.encode(
                "TB_Sensors",
                {
                    "TPS1_Raw": readings.tps1_counts,
                    "TPS2_Raw": readings.tps2_counts,
                    "MotorCurrent": readings.motor_current_a,
                    "SupplyVoltage": readings.supply_voltage_v,
                },
            ),
            self.com.encode(
                "TB_Truth",
                {
                    "TrueAngle": truth.angle_rad,
                    "TrueSpeed": truth.speed_rad_s,
                    "TrueCurrent": truth.current_a,
                    **self._truth_of_faults("TB_Truth", truth.faults),
                },
            ),
        ]
        if self.com.scheduled("TB_FaultTruth", self.emulator.step_index):
            frames.append(
                self.com.encode("TB_FaultTruth", self._truth_of_faults("TB_FaultTruth", truth.faults))
            )
        return frames
