"""The ECU's throttle analog inputs as the emulator produces them: two TPS and the motor current.

A TPS offset is a voltage at the sensor output; an open circuit reads 0 counts (pull-down).
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from etv_hil.dbc import PositionSensorCharacteristic
from etv_hil.plant_emulator.faults import ActiveFaults


@dataclass(frozen=True)
class SensorReadings:
    tps1_counts: int
    tps2_counts: int
    motor_current_a: float
    supply_voltage_v: float


class ThrottleSensors:
    """Two position sensors with opposite slopes on a 12-bit ADC, and a motor current sensor.

    Gaussian noise is drawn from one seeded generator, so a run is reproducible.
    """

    def __init__(
        self,
        tps1: PositionSensorCharacteristic,
        tps2: PositionSensorCharacteristic,
        seed: int = 0,
        tps_noise_counts: float = 1.0,
        current_noise_a: float = 0.01,
    ) -> None:
        self.tps1 = tps1
        self.tps2 = tps2
        self.tps_noise_counts = tps_noise_counts
        self.current_noise_a = current_noise_a
        self._random = random.Random(seed)

    def _tps_counts(
        self, characteristic: PositionSensorCharacteristic, angle_rad: float, offset_v: float, is_open: bool
    ) -> int:
        if is_open:
            return 0
        counts = characteristic.counts_from_angle(angle_rad) + characteristic.counts_from_volts(offset_v)
        if self.tps_noise_counts:
            counts += self._random.gauss(0.0, self.tps_noise_counts)
        return min(max(round(counts), 0), characteristic.adc_max_counts)

    def read(
        self, angle_rad: float, current_a: float, supply_voltage_v: float, faults: ActiveFaults
    ) -> SensorReadings:
        f = faults
        current = current_a
        if self.current_noise_a:
            current += self._random.gauss(0.0, self.current_noise_a)
        return SensorReadings(
            tps1_counts=self._tps_counts(self.tps1, angle_rad, f.tps1_offset_v, f.tps1_open),
            tps2_counts=self._tps_counts(self.tps2, angle_rad, f.tps2_offset_v, f.tps2_open),
            motor_current_a=current,
            supply_voltage_v=supply_voltage_v,
        )
