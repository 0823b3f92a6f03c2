"""The ECU's diagnostic stack on the node's frames: ISO-TP (ISO 15765-2, through ``can-isotp``'s
transport logic, no thread of its own), the UDS server, the DTC memory and its NVM file.

The node hands it the frames of the diagnostic request IDs (``receive``) and calls it once per
control period around the control task's step (``before_step``, ``after_step``); what it sends goes
out with the step's frames. The work per period is bounded, so a tester cannot stretch the control
period: at most ``FRAMES_PER_PERIOD`` received ISO-TP frames are processed, at most one request
per addressing is served, and at most ``INBOX_FRAMES`` wait (a flood beyond is dropped and
counted). The largest response (every DTC with its status) is 40 bytes, 6 frames.

ISO-TP's own timers (N_Bs, N_Cr) run on the host's clock, as the library keeps them; the server's
(S3, the security delay) on the ECU's control periods.
"""

from __future__ import annotations

import logging
import os
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import can
import isotp
from cantools.database.can import Database
from etv_hil.dbc import choice_names, load_database, steps_per_transmission
from etv_hil.ecu.application import MODE_NOMINAL, EcuInputs, EcuOutputs
from etv_hil.ecu.diagnostics.description import Description, load_description
from etv_hil.ecu.diagnostics.dtc_memory import DtcMemory, MemoryDocumentError
from etv_hil.ecu.diagnostics.monitors import live_values, test_results
from etv_hil.ecu.diagnostics.nvm import NvmError, load_nvm, save_nvm
from etv_hil.ecu.diagnostics.routines import FAILED, PASSED, ThrottleSelfTest, status_record
from etv_hil.ecu.diagnostics.uds_server import ServerActions, UdsServer

PADDING_BYTE = 0xCC
"""ISO 15765-2's recommended filler: every frame is 8 bytes, as the DBC declares them."""
FRAMES_PER_PERIOD = 8
INBOX_FRAMES = 64
MAX_REQUEST_BYTES = 64
"""The longest request a service takes (WriteDataByIdentifier of the longest writable DID is 13);
a first frame announcing more gets ISO-TP's overflow flow control."""
NVM_SAVE_INTERVAL_S = 1.0
"""A changed memory is written at most once per second of ECU time (and at every reset, clear and
stop): an NVM is not written every control period."""
ISOTP_LOGGER = "etv_hil.ecu.diagnostics.isotp"
logging.getLogger(ISOTP_LOGGER).setLevel(logging.ERROR)  # its warnings are counted, not printed


def software_version() -> str:
    try:
        return version("etv-hil")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree without install
        return "unknown"


class DiagnosticsError(ValueError):
    """The diagnostics cannot start (a bad NVM file); the message names the file."""


class EcuDiagnostics:
    def __init__(
        self,
        period_s: float,
        identity: Mapping[str, object],
        nvm_path: Path | None = None,
        description: Description | None = None,
        database: Database | None = None,
        random_bytes: Callable[[int], bytes] = os.urandom,
    ) -> None:
        """``identity``: the DID values that do not change (``calibration_identity``,
        ``calibration_sha256``); ``nvm_path``: the NVM file (None: the memory lives in RAM only)."""
        self.period_s = period_s
        self.description = description or load_description()
        database = database or load_database()
        self.physical_id = database.get_message_by_name("Diag_PhysicalRequest").frame_id
        self.functional_id = database.get_message_by_name("Diag_FunctionalRequest").frame_id
        self.response_id = database.get_message_by_name("Diag_Response").frame_id
        self._modes = choice_names(database, "ECU_Status", "OperatingMode")
        self._causes = choice_names(database, "ECU_Status", "LimpHomeCause")
        self._identity = {"software_version": software_version(), **identity}
        self.memory = DtcMemory(self.description)
        self.nvm_path = nvm_path
        stored: dict[str, bytes] = {}
        if nvm_path is not None:
            stored = self._load(nvm_path)
        self.memory.start_operation_cycle()  # ECU start: a new operation cycle
        self.server = UdsServer(
            self.description,
            self.memory,
            self._live,
            lambda: random_bytes(4),
            stored,
            routine_allowed=self._routine_allowed,
        )
        self._setpoint_steps = max(
            1, steps_per_transmission(database.get_message_by_name("Bench_Setpoint"), period_s)
        )
        self._routine: ThrottleSelfTest | None = None
        self._routine_started_s = 0.0
        self._routine_steps = 0
        self._routine_target_rad = 0.0
        self._bench_clear = False
        self._steady_target_rad = float("nan")
        self._steady_since_s = 0.0
        self._last: tuple[EcuInputs, EcuOutputs, int] | None = None
        self._inboxes: dict[int, deque[can.Message]] = {
            self.physical_id: deque(),
            self.functional_id: deque(),
        }
        self._budget = 0
        self._outbox: list[can.Message] = []
        self._now_s = 0.0
        self._saved_at_s = 0.0
        self.statistics_counts: Counter[str] = Counter()
        params = {
            "tx_padding": PADDING_BYTE,
            "stmin": 0,
            "blocksize": 0,
            "max_frame_size": MAX_REQUEST_BYTES,
            "logger_name": ISOTP_LOGGER,
            "wait_func": lambda _s: None,  # never sleep in the control period
        }
        self._physical = isotp.TransportLayerLogic(
            rxfn=lambda _timeout: self._next_frame(self.physical_id),
            txfn=self._send,
            address=isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=self.response_id, rxid=self.physical_id
            ),
            error_handler=self._isotp_error,
            params=params,
        )
        # Functional requests are single frames (ISO 15765-2); the responses go out physically.
        self._functional = isotp.TransportLayerLogic(
            rxfn=lambda _timeout: self._next_frame(self.functional_id),
            txfn=self._send,
            address=isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=self.response_id, rxid=self.functional_id
            ),
            error_handler=self._isotp_error,
            params=params,
        )

    def _load(self, path: Path) -> dict[str, bytes]:
        try:
            document = load_nvm(path)
        except NvmError as exc:
            raise DiagnosticsError(str(exc)) from None
        if document is None:
            return {}
        try:
            self.memory.load_document(document.get("dtc_memory"))
        except MemoryDocumentError as exc:
            raise DiagnosticsError(f"{path}: dtc_memory: {exc}") from None
        stored = {}
        identifiers = document.get("identifiers", {})
        if not isinstance(identifiers, dict):
            raise DiagnosticsError(f"{path}: identifiers: expected a table")
        for did in self.description.dids:
            if did.writable and did.name in identifiers:
                try:
                    data = bytes.fromhex(str(identifiers[did.name]))
                except ValueError:
                    raise DiagnosticsError(f"{path}: identifiers.{did.name}: not hexadecimal") from None
                if not did.check_written(data):
                    raise DiagnosticsError(f"{path}: identifiers.{did.name}: not a value of {did.type}")
                stored[did.name] = data
        return stored

    # --- the node's calls ----------------------------------------------------------------------

    def accepts(self, frame: can.Message) -> bool:
        return not frame.is_extended_id and frame.arbitration_id in self._inboxes

    def receive(self, frame: can.Message) -> None:
        self.statistics_counts["frames_rx"] += 1
        inbox = self._inboxes[frame.arbitration_id]
        if len(inbox) >= INBOX_FRAMES:
            self.statistics_counts["frames_dropped"] += 1
            return
        if frame.is_error_frame or frame.is_remote_frame or frame.is_fd:
            self.statistics_counts["frames_not_classic_data"] += 1
            return
        inbox.append(frame)

    def before_step(self, now_s: float, inputs: EcuInputs) -> tuple[EcuInputs, ServerActions]:
        """Serve what came in since the last period, on the values of the last step; the inputs
        with the clear a ClearDiagnosticInformation asks for, and the server's actions (a reset
        for the node to do before this step)."""
        self._now_s = now_s
        self._budget = FRAMES_PER_PERIOD
        self._bench_clear = inputs.clear_faults  # Bench_DiagRequest's clear: every DTC
        for layer, identifier, functional in (
            (self._physical, self.physical_id, False),
            (self._functional, self.functional_id, True),
        ):
            if self._idle(layer, identifier):
                continue
            layer.process()
            request = layer.recv()
            if request is not None:
                self._serve(bytes(request), functional)
        self.server.tick(now_s)
        actions = self.server.take_actions()
        if actions.clear_latched:
            inputs = replace(inputs, clear_faults=True)
        if actions.reset is not None:
            self.server.restarted()
            self.memory.start_operation_cycle()
            self._routine = None
        if actions.routine == "stop":
            self._routine = None
        elif actions.routine == "start":
            start_rad = (
                self._last[1].target_rad if self._last is not None else self.description.routine.low_rad
            )
            self._routine = ThrottleSelfTest(self.description.routine, start_rad)
            self._routine_started_s, self._routine_steps = now_s, 0
        if self._routine is not None:
            # The self-test owns the target, moved at the setpoint's cycle as the bench would.
            fresh = self._routine_steps % self._setpoint_steps == 0
            if fresh:
                self._routine_target_rad = self._routine.target(now_s - self._routine_started_s)
            self._routine_steps += 1
            inputs = replace(inputs, setpoint_rad=self._routine_target_rad, setpoint_fresh=fresh)
        if actions.reset is not None or actions.clear_latched or actions.stored_changed:
            self.save()
        return inputs, actions

    def after_step(
        self, inputs: EcuInputs, outputs: EcuOutputs, deadline_misses: int, report: bool = True
    ) -> list[can.Message]:
        """Report the step's test results to the memory (unless ``report`` is false: the ECU
        boots); the frames to send with the step's."""
        if self._bench_clear:
            self.memory.clear()  # Bench_DiagRequest clears the memory too (UDS clears its group itself)
            self._bench_clear = False
        self._last = (inputs, outputs, deadline_misses)
        if report:
            self.memory.report(test_results(self.description, outputs), self._snapshot)
        self._follow_routine(outputs)
        routine = self.description.routine
        if (
            outputs.mode != MODE_NOMINAL
            or not abs(outputs.target_rad - self._steady_target_rad) <= routine.steady_rad
        ):
            self._steady_target_rad, self._steady_since_s = outputs.target_rad, self._now_s
        if self.memory.changed and self._now_s - self._saved_at_s >= NVM_SAVE_INTERVAL_S:
            self.save()
        if self._physical.transmitting():
            self._physical.process(do_rx=False)
        frames, self._outbox = self._outbox, []
        return frames

    def save(self) -> None:
        """Write the NVM file (if the ECU has one)."""
        self._saved_at_s = self._now_s
        if self.nvm_path is None:
            self.memory.changed = False
            return
        identifiers = {name: data.hex() for name, data in self.server.stored.items()}
        save_nvm(self.nvm_path, {"dtc_memory": self.memory.to_document(), "identifiers": identifiers})
        self.statistics_counts["nvm_writes"] += 1

    def statistics(self) -> dict[str, object]:
        return {"diagnostics": dict(self.statistics_counts)}

    # --- inside -------------------------------------------------------------------------------

    def _routine_allowed(self) -> bool:
        """The self-test's condition: no routine running, the mode Nominal, the target steady."""
        last = self._last
        return (
            self._routine is None
            and last is not None
            and last[1].mode == MODE_NOMINAL
            and self._now_s - self._steady_since_s >= self.description.routine.steady_s
        )

    def _follow_routine(self, outputs: EcuOutputs) -> None:
        routine = self._routine
        if routine is None:
            return
        elapsed_s = self._now_s - self._routine_started_s
        routine.observe(elapsed_s, outputs.target_rad, outputs.measured_angle_rad)
        if outputs.mode != MODE_NOMINAL or routine.done(elapsed_s):
            status = PASSED if outputs.mode == MODE_NOMINAL and routine.passed else FAILED
            if outputs.mode != MODE_NOMINAL:  # a fault during the sweep: its error then
                angle = outputs.measured_angle_rad
                error = float("inf") if angle is None else abs(angle - outputs.target_rad)
                routine.max_error_rad = max(routine.max_error_rad, error)
            self._routine = None
            self._respond(self.server.routine_finished(status_record(status, routine.max_error_rad)))
            self.statistics_counts["routines"] += 1
        elif (reminder := self.server.pending_reminder(self._now_s)) is not None:
            self._respond(reminder)

    def _serve(self, request: bytes, functional: bool) -> None:
        self.statistics_counts["requests"] += 1
        try:
            response = self.server.handle(request, self._now_s, functional)
        except Exception:  # a fault in a service must not stop the control: generalReject, counted
            self.statistics_counts["server_faults"] += 1
            response = bytes((0x7F, request[0], 0x10))
        if response is not None:
            self._respond(response)

    def _respond(self, response: bytes) -> None:
        if response[0] == 0x7F:
            self.statistics_counts[f"nrc_0x{response[2]:02X}"] += 1
        if self._physical.transmitting():
            # The tester asked again before taking the last answer: the old one is abandoned.
            self._physical.stop_sending()
            self.statistics_counts["responses_abandoned"] += 1
        self._physical.send(response)

    def _idle(self, layer: isotp.TransportLayerLogic, identifier: int) -> bool:
        """Nothing in its inbox, nothing being received or sent, no request waiting to be served
        (a pass may complete several; one is served a period): a pass of the layer would read
        nothing and find no timer running (they run only during a transfer), so it is skipped. Two
        or three passes a period cost about 10 % of an in-process loop's step when no tester talks."""
        return (
            not self._inboxes[identifier]
            and layer.rx_state == layer.RxState.IDLE
            and not layer.transmitting()
            and not layer.available()
        )

    def _next_frame(self, identifier: int) -> isotp.CanMessage | None:
        inbox = self._inboxes[identifier]
        if not inbox or self._budget <= 0:
            return None
        self._budget -= 1
        frame = inbox.popleft()
        return isotp.CanMessage(
            arbitration_id=frame.arbitration_id, dlc=frame.dlc, data=bytes(frame.data), extended_id=False
        )

    def _send(self, message: isotp.CanMessage) -> None:
        self._outbox.append(
            can.Message(arbitration_id=message.arbitration_id, data=bytes(message.data), is_extended_id=False)
        )

    def _isotp_error(self, error: Exception) -> None:
        self.statistics_counts[f"isotp_{type(error).__name__}"] += 1

    def _live(self) -> dict[str, object]:
        values: dict[str, object] = dict(self._identity)
        if self._last is not None:
            values |= live_values(*self._last[:2], self._modes, self._causes, self._last[2])
        else:  # before the first step: nothing measured yet
            values |= {did.source: 0 for did in self.description.dids if did.source not in values}
        return values

    def _snapshot(self) -> bytes:
        live = self._live()
        return b"".join(did.encode(live[did.source]) for did in self.description.snapshot_dids)  # type: ignore[arg-type]
