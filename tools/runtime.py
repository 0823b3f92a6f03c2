"""Schedulers shared by every node: lockstep (event driven, deterministic) and real time (periodic).

A node (the ECU, the plant emulator, the test bench) is a small object that takes frames, says when
its next control step may run, and returns the frames that step sends; the scheduler owns the bus
and the clock, the node owns neither.

* Lockstep: a node steps as soon as every frame due for that step has arrived (the plant on the
  ECU's command, the ECU on the sensor frame and, on setpoint cycles, the setpoint). Simulated time
  advances one control period per step, so runs are exactly repeatable and as fast as the bus.
* Real time: a node steps every control period on its own clock, with whatever frames arrived.
  A step that starts more than one period late is a deadline miss; the missed periods are skipped.
  On a host without a real-time kernel (a shared VM) the process can be descheduled for tens of
  milliseconds; the statistics count those misses, and the ECU's deadline monitoring reacts to a
  peer that went quiet exactly as it would on a real bus.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import can

RECEIVE_POLL_S = 0.05
"""Longest a scheduler blocks on the bus before it looks at its stop flag again."""


class Node(Protocol):
    step_index: int

    def start(self) -> list[can.Message]:
        """Frames to send before the first step."""
        ...

    def on_frame(self, frame: can.Message) -> None: ...

    def ready(self) -> bool:
        """Lockstep: every frame the next step needs has arrived."""
        ...

    def step(self) -> list[can.Message]:
        """Run one control period; return the frames it sends."""
        ...

    def skip(self, periods: int) -> None:
        """Real time: account for control periods that passed without a step (deadline misses)."""
        ...

    @property
    def finished(self) -> bool: ...


class LatencyLog:
    """Latencies in seconds, the latest ``capacity`` of them, summarised as median and p99."""

    def __init__(self, capacity: int = 200_000) -> None:
        self.values: deque[float] = deque(maxlen=capacity)

    def add(self, seconds: float) -> None:
        self.values.append(seconds)

    def summary(self) -> dict[str, float | int | None]:
        if not self.values:
            return {"count": 0, "median_s": None, "p99_s": None}
        ordered = sorted(self.values)
        return {
            "count": len(ordered),
            "median_s": ordered[len(ordered) // 2],
            "p99_s": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
        }


class DeadlockError(RuntimeError):
    """Lockstep nodes are all waiting for frames nobody will send."""


@dataclass
class SchedulerStatistics:
    steps: int = 0
    deadline_misses: int = 0
    max_lateness_s: float = 0.0


def _send_all(bus: can.BusABC, frames: Iterable[can.Message]) -> None:
    for frame in frames:
        bus.send(frame)


def run_lockstep(
    bus: can.BusABC,
    node: Node,
    stop: threading.Event,
    on_step: Callable[[Node], None] | None = None,
    stall_timeout_s: float | None = None,
) -> SchedulerStatistics:
    """Step the node whenever its frames are in, until it is finished or ``stop`` is set.

    With ``stall_timeout_s``, no frame for that long is a ``DeadlockError`` (a peer is gone).
    """
    stats = SchedulerStatistics()
    _send_all(bus, node.start())
    last_frame = time.monotonic()
    while not stop.is_set() and not node.finished:
        frame = bus.recv(timeout=RECEIVE_POLL_S)
        if frame is None:
            if stall_timeout_s is not None and time.monotonic() - last_frame > stall_timeout_s:
                raise DeadlockError(
                    f"lockstep stalled at step {node.step_index}: no frame for {stall_timeout_s:g} s"
                )
            continue
        last_frame = time.monotonic()
        node.on_frame(frame)
        while node.ready() and not node.finished:
            _send_all(bus, node.step())
            stats.steps += 1
            if on_step is not None:
                on_step(node)
    return stats


def run_lockstep_in_process(
    pairs: Sequence[tuple[Node, can.BusABC]],
    until: Callable[[], bool],
    on_step: Callable[[Node], None] | None = None,
) -> None:
    """Run several lockstep nodes in one thread on in-process buses (python-can ``virtual``).

    Frames sent on a virtual bus are queued at the others at once, so if a full round delivers no
    frame and runs no step while ``until`` is still false, the nodes are deadlocked.
    """
    for node, bus in pairs:
        _send_all(bus, node.start())
    while not until():
        progressed = False
        for node, bus in pairs:
            while (frame := bus.recv(timeout=0)) is not None:
                node.on_frame(frame)
                progressed = True
            while node.ready() and not node.finished:
                _send_all(bus, node.step())
                progressed = True
                if on_step is not None:
                    on_step(node)
        if not progressed:
            raise DeadlockError(
                "lockstep nodes are all waiting: " + ", ".join(type(n).__name__ for n, _ in pairs)
            )


class PeriodicTimer:
    """Deadlines every ``period_s`` on a monotonic clock (injectable for tests)."""

    def __init__(self, period_s: float, clock: Callable[[], float] = time.perf_counter) -> None:
        self.period_s = period_s
        self.clock = clock
        self.deadline = clock() + period_s

    def remaining_s(self) -> float:
        return self.deadline - self.clock()

    def next_period(self) -> tuple[float, int]:
        """Move to the next deadline; return the lateness of this step and the periods it missed."""
        lateness = self.clock() - self.deadline
        missed = int(lateness // self.period_s) if lateness >= self.period_s else 0
        self.deadline += self.period_s * (1 + missed)
        return max(lateness, 0.0), missed


def run_realtime(
    bus: can.BusABC,
    node: Node,
    period_s: float,
    stop: threading.Event,
    on_step: Callable[[Node], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> SchedulerStatistics:
    """Step the node every control period, receiving frames in between, until ``stop`` is set."""
    stats = SchedulerStatistics()
    timer = PeriodicTimer(period_s, clock)
    _send_all(bus, node.start())
    while not stop.is_set() and not node.finished:
        while (remaining := timer.remaining_s()) > 0:
            frame = bus.recv(timeout=min(remaining, RECEIVE_POLL_S))
            if frame is not None:
                node.on_frame(frame)
        # Like a COM main function, take every frame already received before the task runs: after
        # a late wake-up the peer's frames are waiting, and are not missing.
        while (frame := bus.recv(timeout=0)) is not None:
            node.on_frame(frame)
        lateness, missed = timer.next_period()
        stats.deadline_misses += missed
        stats.max_lateness_s = max(stats.max_lateness_s, lateness)
        if missed:
            node.skip(missed)
        _send_all(bus, node.step())
        stats.steps += 1
        if on_step is not None:
            on_step(node)
    return stats


WATCHDOG_PERIODS = 1.5
"""A node locked to its input frames steps on its own clock when none came for this long."""


def run_locked(
    bus: can.BusABC,
    node: Node,
    period_s: float,
    stop: threading.Event,
    on_step: Callable[[Node], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> SchedulerStatistics:
    """Real time locked to the input frames, as rusEFI's throttle loop is locked to its ADC: the
    node steps as soon as ``node.ready()`` (its sensor frame is in), and on its own clock only when
    no frame came for ``WATCHDOG_PERIODS`` periods, so that its deadline monitoring still runs when
    the producer goes silent. A step that starts more than a period after its frame is a deadline
    miss; the periods elapsed without a step are accounted to the node (``skip``)."""
    stats = SchedulerStatistics()
    _send_all(bus, node.start())
    last_step = clock()
    frame_arrival: float | None = None
    while not stop.is_set() and not node.finished:
        watchdog = last_step + WATCHDOG_PERIODS * period_s
        frame = bus.recv(timeout=min(max(watchdog - clock(), 0.0), RECEIVE_POLL_S))
        if frame is not None:
            node.on_frame(frame)
            if frame_arrival is None and node.ready():
                frame_arrival = clock()
        now = clock()
        if frame_arrival is None and now < watchdog:
            continue
        while (pending := bus.recv(timeout=0)) is not None:
            node.on_frame(pending)
        elapsed_periods = int((now - last_step) / period_s + 0.5)
        if elapsed_periods > 1:
            node.skip(elapsed_periods - 1)
        if frame_arrival is not None:
            lateness = now - frame_arrival
            stats.max_lateness_s = max(stats.max_lateness_s, lateness)
            stats.deadline_misses += int(lateness // period_s)
        _send_all(bus, node.step())
        stats.steps += 1
        last_step, frame_arrival = now, None
        if on_step is not None:
            on_step(node)
    return stats
