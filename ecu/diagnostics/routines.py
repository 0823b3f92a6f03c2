"""The throttle self-test (RoutineControl 0x31): the plate swept through the control task, judged by
how closely it follows. Pure: the stack asks it for the target of each period and shows it the
plate's angle; no clock of its own (the elapsed ECU time is given)."""

from __future__ import annotations

from etv_hil.ecu.diagnostics.description import RoutineDescription

PASSED = 0
FAILED = 1
STOPPED = 2
RUNNING = 3


class ThrottleSelfTest:
    def __init__(self, routine: RoutineDescription, start_rad: float) -> None:
        self.routine = routine
        self.start_rad = start_rad
        r = routine
        # (end time, target at the end) of each segment: ramp up, hold, ramp down, hold.
        self._segments = [
            (r.ramp_s, r.high_rad),
            (r.ramp_s + r.hold_s, r.high_rad),
            (2 * r.ramp_s + r.hold_s, r.low_rad),
            (2 * r.ramp_s + 2 * r.hold_s, r.low_rad),
        ]
        self.duration_s = self._segments[-1][0]
        self.max_error_rad = 0.0

    def target(self, elapsed_s: float) -> float:
        start_s, start_rad = 0.0, self.start_rad
        for end_s, end_rad in self._segments:
            if elapsed_s < end_s:
                fraction = (elapsed_s - start_s) / (end_s - start_s)
                return start_rad + fraction * (end_rad - start_rad)
            start_s, start_rad = end_s, end_rad
        return self._segments[-1][1]

    def observe(self, elapsed_s: float, target_rad: float, angle_rad: float | None) -> None:
        """The plate's angle at ``elapsed_s``: judged over the second half of each hold."""
        r = self.routine
        for hold_end_s in (r.ramp_s + r.hold_s, self.duration_s):
            if hold_end_s - r.hold_s / 2 <= elapsed_s <= hold_end_s:
                error = float("inf") if angle_rad is None else abs(angle_rad - target_rad)
                self.max_error_rad = max(self.max_error_rad, error)

    def done(self, elapsed_s: float) -> bool:
        return elapsed_s >= self.duration_s

    @property
    def passed(self) -> bool:
        return self.max_error_rad <= self.routine.tolerance_rad


def status_record(status: int, max_error_rad: float) -> bytes:
    """The routine's status record: status byte, largest error (uint16, 0.0001 rad, saturated)."""
    raw = 0xFFFF if max_error_rad == float("inf") else min(round(max_error_rad / 0.0001), 0xFFFF)
    return bytes((status,)) + raw.to_bytes(2, "big")
