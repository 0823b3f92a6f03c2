"""The panel's own loop: the test loop (``tools.testing.HilLoop``) paced to the wall clock and
driven by hand.

Plant, ECU and bench run in this process in lockstep, as in every test: the panel only decides
when to advance them. ``tick`` advances the simulated clock to where the wall clock says it should
be (times ``speed``), in samples of one setpoint cycle (10 ms at 1 ms: the cycle at which the bench
can act); a host that falls behind delays the simulated clock and never races it to catch up
(``MAX_LAG_S``), and since every node waits for its frames a late host can never make the ECU see
a timeout. ``pause`` stops the clock, ``single_step`` runs one sample.

What the page asks (a target, a fault, clear DTC, record) is validated where it is asked, in the
caller's thread (a bad value is a ``PanelRequestError`` naming it), and carried out by the loop's
thread between two samples: only that thread touches the nodes. Each request returns a future.

Record starts the loop over at t = 0 (a run is replayable only from the state a scenario starts
in) and writes an ordinary run folder (``tools.runs.folder``); stop writes its ``scenario.toml``,
whose hold-interpolated ``points`` reference and ``[[faults]]`` are what was done by hand, so that
``etv-hil run`` of it gives the same signals in lockstep (tested), ``panel.log`` (the actions as
they were taken), ``metrics.json`` and the figures; the loop then starts over, unrecorded.

Attached to a bus (``bus``), the loop is ``tools.panel.attached``'s real-time bench instead: the
clock is the bus's, so pause, single step and speed are refused, and a recording is real time.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from etv_hil.dbc import choice_names, load_database, signal_limits
from etv_hil.dbc.codec import MessageCodec
from etv_hil.plant_emulator.faults import CLEAR_ALL, fault_kinds, fault_value_range
from etv_hil.tools.analysis.metrics import RunMetrics
from etv_hil.tools.campaigns.sampling import to_toml
from etv_hil.tools.panel.attached import AttachedBus, AttachedLoop
from etv_hil.tools.runs.folder import Recording, finish
from etv_hil.tools.runtime.bus import BusSettings
from etv_hil.tools.runtime.timing import DEFAULT_CONTROL_PERIOD_S
from etv_hil.tools.testbench.scenario import SAFE_NAME, Scenario, parse_scenario
from etv_hil.tools.testing.loop import DEFAULT_SCENARIO, HilLoop

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

_DATABASE = load_database()
TARGET_RANGE_RAD = signal_limits(_DATABASE, "Bench_Setpoint", "TargetAngle")
SAMPLE_PERIOD_S = _DATABASE.get_message_by_name("Bench_Setpoint").cycle_time * 1e-3
"""One sample of the live plots, and the smallest step the clock moves by: a setpoint cycle."""
HISTORY_SAMPLES = 3000
"""Samples kept for a page that connects (30 s at 10 ms)."""
MAX_LAG_S = 0.25
"""Wall time the loop may be behind the wall clock before it gives up catching up (a slip)."""
MAX_SAMPLES_PER_TICK = 10
"""Samples one tick runs at most, so that a request waits 0.1 s of simulated time at most."""
SPEED_RANGE = (0.05, 10.0)
MAX_FAULT_DURATION_S = 3600.0
DTC_SIGNALS = tuple(
    signal.name
    for signal in _DATABASE.get_message_by_name("ECU_Status").signals
    if signal.name.startswith("DTC_")
)
SAMPLE_FIELDS = (
    "time_s",
    "target_rad",
    "angle_rad",
    "duty_pct",
    "current_a",
    "est_fault_v",
    "applied_fault_v",
    "mu1",
    "mu2",
    "mu3",
    "mu4",
)
"""What each live sample holds, in order (the page's plots)."""
RATE_WINDOW_SAMPLES = 50
"""Frame rates are counted over this many samples (0.5 s at 10 ms)."""


class PanelRequestError(ValueError):
    """A request the panel refuses; the message names the value and what was expected."""


@dataclass
class ManualFault:
    kind: str
    value: float
    start_s: float
    end_s: float | None = None


def default_scenario(
    profile: str = "loh2013", period_s: float = DEFAULT_CONTROL_PERIOD_S, initial_rad: float = 0.3
) -> Scenario:
    """The panel's plant and ECU without a scenario file: the test loop's default."""
    text = DEFAULT_SCENARIO.format(period_s=period_s, seed=1, initial_rad=initial_rad, profile=profile)
    return parse_scenario(text, "<panel>")


def _number(value: object, what: str, low: float, high: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise PanelRequestError(f"{what} {value!r}: expected a number from {low:g} to {high:g} {unit}")
    if not low <= value <= high:
        raise PanelRequestError(f"{what} {value!r}: outside {low:g} to {high:g} {unit}")
    return float(value)


class PanelLoop:
    """A ``HilLoop`` in its own thread, paced to the wall clock (module docstring).

    ``scenario``: its plant, ECU and scheduled faults are used, its reference is not (the target is
    the panel's). ``clock``: the wall clock (seconds); a test gives its own to pace deterministically
    and calls ``tick`` itself instead of ``start``. ``bus``: attached to that bus, as the test
    bench of the ECU and the plant already there (``tools.panel.attached``): they run in real
    time, so the panel cannot pause them or change their speed; the scenario then gives only the
    ECU's calibration (the target clamp) and the control period."""

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        controller: str | None = None,
        arith: str | None = None,
        calibration: Path | None = None,
        speed: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        bus: BusSettings | None = None,
    ) -> None:
        self.scenario = scenario or default_scenario()
        self._attached = None if bus is None else AttachedBus(bus)
        """Attached to a bus: the panel is the test bench of the ECU and the plant on it."""
        self.controller = controller or self.scenario.controller
        self.arith = arith or self.scenario.arith
        self._calibration_file = calibration
        self._clock = clock
        self._speed = _number(speed, "speed", *SPEED_RANGE, "x real time")
        kinds = fault_kinds()
        self.fault_kinds = {kind: fault_value_range(kind) for kind in kinds}
        """Each DBC fault kind with its value's range and unit (the page's fault buttons)."""
        fault_message = _DATABASE.get_message_by_name("Bench_FaultInject")
        self._fault_codec = MessageCodec(fault_message)
        self._fault_kind_values = choice_names(_DATABASE, "Bench_FaultInject", "FaultKind")
        self._requests: queue.SimpleQueue[tuple[Callable[[], Any], Future[Any]]] = queue.SimpleQueue()
        self._wake = threading.Event()
        self._lock = threading.Lock()  # the history and the published status
        self._history: deque[tuple[float, ...]] = deque(maxlen=HISTORY_SAMPLES)
        self._sequence = 0
        """Samples taken since the panel started (a page asks for those after its last)."""
        self.epoch = 0
        """Counts the loop's restarts (record, stop): a page clears its plots on a new epoch."""
        self._thread: threading.Thread | None = None
        self._stopping = False
        self.slips = 0
        """Times the loop fell more than ``MAX_LAG_S`` behind the wall clock and let it go."""
        self.lag_s = 0.0
        """How far (wall time) the simulated clock was behind the wall clock after the last tick."""
        self.max_lag_s = 0.0
        self._recent_lags_s: deque[float] = deque(maxlen=round(1.0 / SAMPLE_PERIOD_S))
        self._paused = False
        self._recording: Path | None = None
        self._record_started = 0.0
        self._metrics: RunMetrics | None = None
        try:
            self._loop = self._new_loop(None, self.scenario.start_angle_rad)
        except BaseException:
            if self._attached is not None:
                self._attached.close()
            raise
        if isinstance(self._loop, AttachedLoop):
            self._loop.start()
        self._status: dict[str, Any] = {}
        self._next_sample_s = 0.0
        self._reanchor()
        self._publish()

    # --- requests (any thread) ---------------------------------------------------------------

    def set_target(self, angle_rad: object) -> Future[None]:
        """The target the bench sends (rad), within what ``Bench_Setpoint.TargetAngle`` carries."""
        angle = _number(angle_rad, "target", *TARGET_RANGE_RAD, "rad")
        return self._request(lambda: self._set_target(angle))

    def inject_fault(self, kind: object, value: object = 0.0, duration_s: object = None) -> Future[None]:
        """Apply a plant fault by DBC kind, with its value and, optionally, a duration (simulated s)."""
        if not isinstance(kind, str) or kind not in self.fault_kinds:
            raise PanelRequestError(f"fault kind {kind!r}: expected one of {', '.join(self.fault_kinds)}")
        low, high, unit = self.fault_kinds[kind]
        amount = _number(value, f"{kind} value", low, high, unit)
        duration = None
        if duration_s is not None:
            duration = _number(duration_s, f"{kind} duration_s", 0.0, MAX_FAULT_DURATION_S, "s")
            if duration <= 0:
                raise PanelRequestError(f"{kind} duration_s {duration_s!r}: expected more than 0 s")
        return self._request(lambda: self._inject(kind, amount, duration))

    def remove_fault(self, kind: object) -> Future[None]:
        if not isinstance(kind, str) or kind not in self.fault_kinds:
            raise PanelRequestError(f"fault kind {kind!r}: expected one of {', '.join(self.fault_kinds)}")
        return self._request(lambda: self._remove(kind))

    def clear_faults(self) -> Future[None]:
        """Remove every fault applied by hand (``FaultKind`` ``Clear``; a scenario's stay)."""
        return self._request(self._clear_faults)

    def clear_dtc(self) -> Future[None]:
        """The tester's ``ClearLatchedFaults`` request: the ECU leaves limp-home if it can."""
        return self._request(self._clear_dtc)

    def pause(self) -> Future[None]:
        self._own_clock("pause")
        return self._request(self._pause)

    def resume(self) -> Future[None]:
        self._own_clock("resume")
        return self._request(self._resume)

    def single_step(self) -> Future[None]:
        """One sample (a setpoint cycle) while paused."""
        self._own_clock("single step")
        return self._request(self._single_step)

    def set_speed(self, speed: object) -> Future[None]:
        value = _number(speed, "speed", *SPEED_RANGE, "x real time")
        self._own_clock("speed")
        return self._request(lambda: self._set_speed(value))

    def _own_clock(self, what: str) -> None:
        if self._attached is not None:
            raise PanelRequestError(
                f"{what}: attached to {self._attached.where}, where the ECU and the plant run in real "
                "time (a paused bench would time their setpoint out)"
            )

    @property
    def attached_to(self) -> str | None:
        """The bus the panel is attached to, or None (its own loop)."""
        return None if self._attached is None else self._attached.where

    def start_recording(self, folder: Path) -> Future[Path]:
        """Start over at t = 0, recording to ``folder`` (an ordinary run folder)."""
        return self._request(lambda: self._start_recording(Path(folder)))

    def stop_recording(self) -> Future[dict[str, Any]]:
        """Finish the run folder; the future's result says where it is and its headline metrics."""
        return self._request(self._stop_recording)

    # --- what the page reads (any thread) ----------------------------------------------------

    def samples_since(self, sequence: int) -> tuple[int, list[tuple[float, ...]]]:
        """The samples taken after ``sequence`` (as far as the history goes) and the newest's number."""
        with self._lock:
            newest = self._sequence
            count = min(max(newest - sequence, 0), len(self._history))
            samples = list(self._history)[len(self._history) - count :] if count else []
        return newest, samples

    def status(self) -> dict[str, Any]:
        """The loop's state as of the last sample: clock, mode, DTCs, faults, frame counts."""
        with self._lock:
            return dict(self._status)

    @property
    def time_s(self) -> float:
        return self._loop.time_s

    @property
    def recording(self) -> Path | None:
        return self._recording

    # --- running -----------------------------------------------------------------------------

    def start(self) -> None:
        """Run ``tick`` in a thread of its own until ``close``."""
        self._reanchor()
        self._thread = threading.Thread(target=self._run, name="panel-loop", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread; a recording in progress is finished (its folder written)."""
        self._stopping = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._recording is not None:
            self._stop_recording(restart=False)
        self._loop.close()
        if self._attached is not None:
            self._attached.close()
        self._fail_pending()

    def tick(self) -> None:
        """Carry out the requests, then advance the simulated clock to the wall clock's time."""
        self._run_requests()
        if self._attached is not None:
            failure = self._loop.failure
            if failure is not None:  # the bench's thread ended: the page says why, not a frozen clock
                with self._lock:
                    self._status["error"] = failure
            # The bench keeps its own real-time clock: take the samples it has gone past.
            if self._loop.time_s >= self._next_sample_s:
                self._sample(advance=False)
                self._next_sample_s = self._loop.time_s + SAMPLE_PERIOD_S
                self._publish()
            return
        if self._paused:
            return
        for _ in range(MAX_SAMPLES_PER_TICK):
            behind = self._due_s() - self._loop.time_s
            if behind > MAX_LAG_S * self._speed:
                # A late host delays the simulated clock; racing it to catch up would show the
                # page a burst, and the nodes in lockstep never notice either way.
                self.slips += 1
                self._anchor_wall = self._clock() - (SAMPLE_PERIOD_S / self._speed)
                self._anchor_sim = self._loop.time_s
                behind = SAMPLE_PERIOD_S
            if behind < SAMPLE_PERIOD_S - 1e-9:
                break
            self._sample()
            self._run_requests()
            if self._paused:
                return
        self.lag_s = max(self._due_s() - self._loop.time_s, 0.0) / self._speed
        self.max_lag_s = max(self.max_lag_s, self.lag_s)
        self._recent_lags_s.append(self.lag_s)
        self._publish()

    def _run(self) -> None:
        while not self._stopping:
            try:
                self.tick()
            except Exception as exc:  # the loop failed (a bug): say so on the page, keep serving
                with self._lock:
                    self._status["error"] = f"the loop stopped: {exc}"
                self._paused = True
            if self._paused:
                self._wake.wait()
            else:
                next_due = (
                    self._anchor_wall + (self._loop.time_s + SAMPLE_PERIOD_S - self._anchor_sim) / self._speed
                )
                self._wake.wait(max(next_due - self._clock(), 0.0))
            self._wake.clear()

    def _due_s(self) -> float:
        return self._anchor_sim + (self._clock() - self._anchor_wall) * self._speed

    def _reanchor(self) -> None:
        self._anchor_wall = self._clock()
        self._anchor_sim = self._loop.time_s

    def _request(self, action: Callable[[], Any]) -> Future[Any]:
        future: Future[Any] = Future()
        if self._stopping:
            future.set_exception(PanelRequestError("the panel is stopping"))
            return future
        self._requests.put((action, future))
        self._wake.set()
        return future

    def _run_requests(self) -> None:
        for action, future in _drained(self._requests):
            try:
                future.set_result(action())
            except PanelRequestError as exc:
                future.set_exception(exc)
            except Exception as exc:  # a request the loop failed to carry out: the page hears of it
                future.set_exception(PanelRequestError(f"the loop failed: {type(exc).__name__}: {exc}"))
                raise

    def _fail_pending(self) -> None:
        for _, future in _drained(self._requests):
            future.set_exception(PanelRequestError("the panel stopped"))

    # --- inside the loop's thread ------------------------------------------------------------

    def _new_loop(self, folder: Path | None, target_rad: float) -> HilLoop | AttachedLoop:
        loop: HilLoop | AttachedLoop
        if self._attached is not None:
            loop = AttachedLoop(self._attached, self.scenario, self._calibration_file, folder, target_rad)
        else:
            loop = HilLoop(
                self.scenario,
                controller=self.controller,
                arith=self.arith,
                calibration=self._calibration_file,
                folder=folder,
            )
            loop.set_target(target_rad)
        self._target_rad = target_rad
        self._manual: dict[str, ManualFault] = {}
        self._manual_log: list[ManualFault] = []
        self._pending_end: dict[str, float] = {}
        """Faults given a duration: when (simulated s) the panel removes them."""
        self._diagnostics_s: list[float] = []
        self._actions: list[str] = [f"{0.0:10.3f} s  target {target_rad:.4f} rad"]
        self._memberships = loop.calibration.fftc.model
        self._metrics = None
        self._rate_counts: dict[str, int] = {}
        self._rate_time_s = 0.0
        self._rates_hz: dict[str, float] = {}
        self._node_rejections: dict[str, object] = {}
        """The ECU's and the plant's own rejections by message (own loop; attached, they keep them)."""
        if folder is not None:
            accommodated = choice_names(_DATABASE, "ECU_Status", "OperatingMode")["FaultAccommodated"]
            self._metrics = RunMetrics(self.scenario.settle_window_s, accommodated)
            loop.bench.recorder.sinks.append(self._metrics.update)
        with self._lock:
            self._history.clear()
        self.epoch += 1
        return loop

    def _log(self, text: str) -> None:
        self._actions.append(f"{self._loop.time_s:10.3f} s  {text}")

    def _set_target(self, angle_rad: float) -> None:
        self._loop.set_target(angle_rad)
        self._target_rad = angle_rad
        self._log(f"target {angle_rad:.4f} rad")

    def _applied_value(self, kind: str, value: float) -> float:
        """The value as the plant decodes it from ``Bench_FaultInject`` (the DBC's resolution): what
        the replay's scheduled fault must carry to give the same signals."""
        frame = {
            "CRC": 0,
            "AliveCounter": 0,
            "FaultKind": self._fault_kind_values[kind],
            "FaultActive": 1,
            "FaultValue": value,
        }
        return float(self._fault_codec.decode(self._fault_codec.encode(frame))["FaultValue"])

    def _sending_step(self) -> int:
        """The step at which the bench sends a frame asked for now: its next setpoint cycle
        (``HilLoop``'s frames go out ahead of a setpoint). The plant has sampled that step by then,
        so a fault acts from the step after it."""
        bench = self._loop.bench
        step = bench.step_index
        while not bench.com.scheduled("Bench_Setpoint", step):
            step += 1
        return step

    def _effective_s(self) -> float:
        """When a fault frame asked for now acts on the plant (simulated s)."""
        return (self._sending_step() + 1) * self.scenario.control_period_s

    def _inject(self, kind: str, value: float, duration_s: float | None) -> None:
        now = self._effective_s()
        self._loop.inject_fault(kind, value)
        self._end_manual(kind, now)
        fault = ManualFault(kind, self._applied_value(kind, value), now)
        self._manual[kind] = fault
        self._manual_log.append(fault)
        if duration_s is not None:
            self._pending_end[kind] = now + duration_s
        else:
            self._pending_end.pop(kind, None)
        until = "" if duration_s is None else f" for {duration_s:g} s"
        self._log(f"fault {kind} {value:g}{until}")

    def _end_manual(self, kind: str, now: float) -> None:
        fault = self._manual.pop(kind, None)
        if fault is not None:
            fault.end_s = now

    def _remove(self, kind: str) -> None:
        now = self._effective_s()
        self._loop.remove_fault(kind)
        self._end_manual(kind, now)
        self._pending_end.pop(kind, None)
        self._log(f"remove fault {kind}")

    def _clear_faults(self) -> None:
        now = self._effective_s()
        self._loop.clear_faults()
        for kind in list(self._manual):
            self._end_manual(kind, now)
        self._pending_end.clear()
        self._log(f"fault {CLEAR_ALL}")

    def _clear_dtc(self) -> None:
        sent_s = self._sending_step() * self.scenario.control_period_s
        self._loop.clear_latched_faults()
        self._diagnostics_s.append(sent_s)
        self._log("clear DTC (ClearLatchedFaults)")

    def _pause(self) -> None:
        self._paused = True
        self._publish()

    def _resume(self) -> None:
        self._paused = False
        self._reanchor()

    def _single_step(self) -> None:
        if not self._paused:
            raise PanelRequestError("single step: pause the loop first")
        self._sample()
        self._publish()

    def _set_speed(self, speed: float) -> None:
        self._speed = speed
        self._reanchor()

    def _sample(self, advance: bool = True) -> None:
        """Run one setpoint cycle (``advance``; else the bench ran it) and keep its sample."""
        for kind, end_s in list(self._pending_end.items()):
            if self._loop.time_s >= end_s - 1e-9:
                self._remove(kind)
        if advance:
            self._loop.advance(SAMPLE_PERIOD_S)
        loop = self._loop

        def read(message: str, signal: str) -> float:
            try:
                return loop.signal(message, signal)
            except LookupError:
                return math.nan

        est_angle, est_speed = read("ECU_Estimates", "EstAngle"), read("ECU_Estimates", "EstSpeed")
        if math.isfinite(est_angle) and math.isfinite(est_speed):
            memberships = self._memberships.memberships(est_angle - self._memberships.theta0_rad, est_speed)
        else:
            memberships = (math.nan,) * 4
        sample = (
            loop.time_s,
            self._target_rad,
            read("TB_Truth", "TrueAngle"),
            read("ECU_Command", "DutyCycle"),
            read("TB_Truth", "TrueCurrent"),
            read("ECU_Estimates", "EstFault"),
            read("TB_Truth", "AppliedFaultVoltage"),
            *memberships,
        )
        with self._lock:
            self._history.append(sample)
            self._sequence += 1
        if self._sequence % RATE_WINDOW_SAMPLES == 0:
            self._count_rates()

    def _count_rates(self) -> None:
        """Frames per simulated second of each message the bench receives, since the last count."""
        counts = {name: channel.accepted for name, channel in self._loop.bench.com.rx.items()}
        now = self._loop.time_s
        if self._rate_counts and now > self._rate_time_s:
            self._rates_hz = {
                name: (count - self._rate_counts.get(name, 0)) / (now - self._rate_time_s)
                for name, count in counts.items()
            }
        self._rate_counts, self._rate_time_s = counts, now
        self._node_rejections = {
            name: statistics.get("frames_rejected_by_message", {})
            for name, statistics in self._loop.node_statistics().items()
        }

    def _publish(self) -> None:
        loop = self._loop

        def status_name(read: Callable[[], str]) -> str | None:
            try:
                return read()
            except LookupError:  # no ECU_Status yet
                return None

        dtcs = {}
        for name in DTC_SIGNALS:
            try:
                dtcs[name.removeprefix("DTC_")] = bool(loop.signal("ECU_Status", name))
            except LookupError:
                dtcs[name.removeprefix("DTC_")] = False
        frames = {
            name: {
                "accepted": channel.accepted,
                "rate_hz": self._rates_hz.get(name),
                "rejected": dict(channel.rejected),
            }
            for name, channel in loop.bench.com.rx.items()
        }
        status = {
            "time_s": loop.time_s,
            "epoch": self.epoch,
            "paused": self._paused,
            "speed": self._speed,
            "lag_s": self.lag_s,
            "max_lag_s": self.max_lag_s,
            "recent_max_lag_s": max(self._recent_lags_s, default=0.0),
            "slips": self.slips,
            "target_rad": self._target_rad,
            "mode": status_name(lambda: loop.mode),
            "limp_home_cause": status_name(lambda: loop.limp_home_cause),
            "dtcs": dtcs,
            "faults": {kind: fault.value for kind, fault in self._manual.items()},
            "recording": None if self._recording is None else str(self._recording),
            "frames": frames,
            "node_rejections": self._node_rejections,
            "controller": self.controller,
            "arith": self.arith,
            "attached_to": self.attached_to,
        }
        with self._lock:
            error = self._status.get("error")
            self._status = status if error is None else status | {"error": error}

    def _start_recording(self, folder: Path) -> Path:
        if self._recording is not None:
            raise PanelRequestError(f"record: already recording to {self._recording}")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise PanelRequestError(f"record: cannot create {folder}: {exc.strerror}") from None
        self._swap_loop(folder).close()
        self._recording = folder
        self._record_started = time.perf_counter()
        self._publish()
        return folder

    def _swap_loop(self, folder: Path | None) -> HilLoop | AttachedLoop:
        """Start a new loop (recording to ``folder``) in place of the current one, which is
        returned stopped, to be closed. Attached, the new bench is made before the old one stops,
        so that the bus goes without a bench for a period or two only (the ECU's setpoint timeout
        is five cycles)."""
        old = self._loop
        applied, ends = dict(self._manual), dict(self._pending_end)
        new = self._new_loop(folder, self._target_rad)
        if isinstance(old, AttachedLoop):
            # The plant on the bus keeps the faults applied by hand: the new bench's t = 0 has them.
            for kind, fault in applied.items():
                self._manual[kind] = ManualFault(kind, fault.value, 0.0)
                self._manual_log.append(self._manual[kind])
                self._actions.append(f"{0.0:10.3f} s  fault {kind} {fault.value:g} (applied before)")
            self._pending_end = {kind: end_s - old.time_s for kind, end_s in ends.items()}
            old.stop()
        if isinstance(new, AttachedLoop):
            new.start()
        self._loop = new
        self._next_sample_s = 0.0
        self._reanchor()
        return old

    def _stop_recording(self, restart: bool = True) -> dict[str, Any]:
        folder = self._recording
        if folder is None:
            raise PanelRequestError("stop: not recording")
        metrics = self._metrics
        assert metrics is not None
        scenario = self.replay_scenario()
        (folder / "scenario.toml").write_text(scenario.text)
        (folder / "panel.log").write_text("\n".join(self._actions) + "\n")
        loop = self._swap_loop(None) if restart else self._loop
        loop.close()
        assert loop.signals_csv is not None
        statistics = loop.node_statistics()
        own = self._attached is None
        result = finish(
            scenario,
            loop.calibration,
            loop.bench,
            Recording(loop.signals_csv, metrics),
            "lockstep" if own else "realtime",
            self.controller,
            self.arith,
            statistics.get("ecu", {}),
            statistics.get("plant", {}),
            folder,
            "direct (in process), paced by etv-hil panel"
            if own
            else f"{loop.where}, attached by etv-hil panel",
            time.perf_counter() - self._record_started,
            figures=True,
        )
        self._recording = None
        if restart:
            self._publish()
        return {
            "folder": str(folder),
            "duration_s": scenario.duration_s,
            "rms_error_rad": result.metrics.get("rms_error_rad"),
        }

    def replay_scenario(self) -> Scenario:
        """The scenario of what was done by hand since the loop started: the original's plant, ECU
        and faults, the panel's target as hold-interpolated points, the faults applied by hand."""
        loop = self._loop
        data = tomllib.loads(self.scenario.text) if self.scenario.text else {}
        name = f"panel-{self.scenario.name}"[:100]
        data["name"] = name if SAFE_NAME.fullmatch(name) else "panel"
        data["duration_s"] = loop.time_s
        data["reference"] = {
            "kind": "points",
            "interpolation": "hold",
            "points": [[time_s, angle] for time_s, angle in loop.target_points],
        }
        ecu = data.get("ecu", {})
        if self._calibration_file is not None:
            data["ecu"] = {"file": str(self._calibration_file.resolve())}
        elif self.scenario.ecu_file is not None:
            data["ecu"] = ecu | {"file": str(self.scenario.ecu_file)}
        data["controller"] = {"name": self.controller, "arith": self.arith}
        faults = list(data.get("faults", []))
        for fault in self._manual_log:
            entry: dict[str, object] = {"kind": fault.kind, "start_s": fault.start_s, "value": fault.value}
            if fault.end_s is not None:
                entry["end_s"] = fault.end_s
            faults.append(entry)
        if faults:
            data["faults"] = faults
        if self._diagnostics_s:
            data["diagnostics"] = [
                {"time_s": time_s, "service": "ClearLatchedFaults"} for time_s in self._diagnostics_s
            ]
        if self._attached is None:
            text = (
                "# What was done by hand in etv-hil panel, as a scenario: `etv-hil run` of it replays it.\n"
            )
        else:
            text = (
                f"# What was done by hand in etv-hil panel on {self._attached.where}, in real time (the\n"
                "# times are the bench's steps when each request went out; not a lockstep replay).\n"
            )
        return parse_scenario(text + to_toml(data), str(self._recording or "<panel>"))


def _drained(requests: queue.Queue) -> Iterator:
    """The queued requests, taken one by one until the queue is empty (never waiting)."""
    while True:
        try:
            yield requests.get_nowait()
        except queue.Empty:
            return
