"""What XCP's DAQ costs the ECU (``etv-hil bench``): the control step's time with DAQ lists running
beside the step without, and the bus load the DAQ packets add.

Cases on the in-process lockstep loop (the fixed-point FFTC, 1 ms): no DAQ; classic CAN with 5
entries on the control-period event plus 20 on the 10 ms event, in the memory map's 16- and 8-bit
variants (``compact``: 3 entries a packet) and the same variables in their 32-bit form (one entry
a packet); CAN FD (64-byte packets) with 20 entries on the control-period event. The lists are
configured through the slave's own commands (no master library needed), and the step is timed
around the ECU node's ``step``, DAQ sampling and packing included. Every frame the loop's nodes
send is counted. Bus load, classic (11-bit IDs, 47 + 8n bits a frame): without stuff bits, with
the frames' own stuff bits (each frame's bit stream stuffed as ISO 11898-1 says, its CRC-15
computed), and at worst (34 + 8n - 1) / 4 stuff bits, of 500 kbit/s; the DAQ frames alone and
with the loop's own traffic beside them. CAN FD against an arbitration rate of 500 kbit/s and a
data rate of 2 Mbit/s (ISO 11898-1 CAN FD frame, stuff count and CRC-17/21 with their fixed stuff
bits; dynamic stuff bits in the data phase up to 1/4).
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from etv_hil.dbc import load_database
from etv_hil.ecu.diagnostics.description import security_key
from etv_hil.ecu.xcp.memory import measurement
from etv_hil.ecu.xcp.protocol import KEY_CONSTANT, MODE_TIMESTAMP, TIMESTAMP_SIZE, Cmd
from etv_hil.tools.checks.bench_scenario import bench_scenario
from etv_hil.tools.runtime.timing import percentiles

NOMINAL_BIT_RATE = 500_000
DATA_BIT_RATE = 2_000_000
HOT_1MS = ("AngleEstimated_16", "SpeedEstimated_16", "AngleTarget_16", "DutyCycle", "FaultEstimated_16")
"""The control-period list: the pyxcp test's five variables."""
SLOW_10MS = (
    *(
        f"{name}_16"
        for name in (
            "AngleMeasured",
            "FaultAdditive",
            "Effectiveness",
            "Disturbance",
            "FaultResidual",
            "DetectionThreshold",
            "ResistanceIdentified",
            "MotorConstantIdentified",
            "Membership1",
            "Membership2",
            "Membership3",
            "Membership4",
            "MotorCurrent",
            "SupplyVoltage",
        )
    ),
    "Tps1Counts",
    "Tps2Counts",
    "OperatingMode",
    "BridgeEnabled",
    "LimpHomeCause",
    "DtcFlags",
)
"""The 10 ms list: the rest of the state, the estimates and the status."""


def wide(names: tuple[str, ...]) -> tuple[str, ...]:
    """The same variables in the memory map's full-width form (``AngleTarget_16`` is ``AngleTarget``)."""
    return tuple(name.rsplit("_", 1)[0] if name[-1].isdigit() and "_" in name else name for name in names)


EVALUATION_FRAMES = ("TB_Truth", "TB_FaultTruth", "ECU_Estimates", "ECU_FaultEstimates")
"""The loop's measurement and ground-truth frames, which a real rig does not send (XCP measures
what ECU_Estimates carries); the rest is the control traffic DAQ shares a vehicle's bus with."""
FD_20 = (*(name for name in wide(HOT_1MS + SLOW_10MS) if measurement(name).dtype.size == 4), "StepCounter")
"""CAN FD's 1 ms list: 20 32-bit variables."""
assert len(FD_20) == 20
CASES: dict[str, tuple[bool, list[tuple[int, tuple[str, ...]]]]] = {
    "none": (False, []),
    "classic_5_at_1ms_20_at_10ms": (False, [(0, HOT_1MS), (1, SLOW_10MS)]),
    "classic_32bit_5_at_1ms_20_at_10ms": (False, [(0, wide(HOT_1MS)), (1, wide(SLOW_10MS))]),
    "fd_20_at_1ms": (True, [(0, FD_20)]),
}
"""Per case: CAN FD or not, and its DAQ lists as (event channel, measurement names)."""


def classic_frame_bits(data_bytes: int) -> tuple[int, int]:
    """A classic CAN data frame with an 11-bit ID: its bits without stuffing and at worst."""
    bits = 47 + 8 * data_bytes
    return bits, bits + (34 + 8 * data_bytes - 1) // 4


def _crc15(bits: list[int]) -> int:
    """CAN's CRC-15 (polynomial 0x4599, ISO 11898-1) of a bit sequence."""
    crc = 0
    for bit in bits:
        feedback = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return crc


def classic_frame_stuffed_bits(identifier: int, data: bytes) -> int:
    """A classic CAN data frame with an 11-bit ID as it goes on the bus: its 47 + 8n bits and the
    stuff bits its own content needs (after five equal bits from SOF to the CRC's end, one of
    the other level, which counts in the next run)."""
    fields = [(0, 1), (identifier, 11), (0, 3), (len(data), 4), *((byte, 8) for byte in data)]
    bits = [(value >> shift) & 1 for value, width in fields for shift in range(width - 1, -1, -1)]
    crc = _crc15(bits)
    bits += [(crc >> shift) & 1 for shift in range(14, -1, -1)]
    stuffed, run, last = 0, 0, -1
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            stuffed += 1
            last, run = 1 - bit, 1
    return classic_frame_bits(len(data))[0] + stuffed


def fd_frame_time_s(data_bytes: int, worst: bool) -> float:
    """A CAN FD frame with an 11-bit ID and bit rate switch: its time on the bus."""
    nominal = 17 + 1 + 2 + 7 + 3  # SOF..BRS; CRC delimiter, ACK, EOF, IFS
    crc = 17 if data_bytes <= 16 else 21
    data = 1 + 4 + 8 * data_bytes + 4 + crc + math.ceil((crc + 4) / 4)  # ESI, DLC, data, stuff count
    if worst:
        data += (1 + 4 + 8 * data_bytes) // 4
    return nominal / NOMINAL_BIT_RATE + data / DATA_BIT_RATE


def _configure(
    request: Callable[[bytes], bytes], max_dto: int, lists: list[tuple[int, tuple[str, ...]]]
) -> None:
    """DAQ lists of the measurements ``names`` on each ``(event, names)``, started, through
    ``request`` (a command's bytes to the slave's response); each list's entries packed as
    ``etv-hil xcp``'s master packs them (``xcp_master.plan_odts``: the small ones beside the
    timestamp; not imported, it needs pyxcp)."""

    def command(*data: int) -> bytes:
        response = request(bytes(data))
        if response[0] != 0xFF:
            raise RuntimeError(f"the XCP slave refused {bytes(data).hex()}: {response.hex()}")
        return response

    command(Cmd.CONNECT, 0)
    for resource in (0x01, 0x04):
        seed = command(Cmd.GET_SEED, 0, resource)
        command(Cmd.UNLOCK, 4, *security_key(seed[2:], KEY_CONSTANT))
    command(Cmd.FREE_DAQ)
    command(Cmd.ALLOC_DAQ, 0, len(lists), 0)
    plans = []
    for number, (_event, names) in enumerate(lists):
        odts: list[list[Any]] = [[]]
        room = max_dto - 1 - TIMESTAMP_SIZE
        for entry in sorted((measurement(name) for name in names), key=lambda e: e.dtype.size):
            if entry.dtype.size > room:
                odts.append([])
                room = max_dto - 1
            odts[-1].append(entry)
            room -= entry.dtype.size
        plans.append(odts)
        command(Cmd.ALLOC_ODT, 0, *struct.pack("<H", number), len(odts))
    for number, odts in enumerate(plans):
        for odt_number, odt in enumerate(odts):
            command(Cmd.ALLOC_ODT_ENTRY, 0, *struct.pack("<H", number), odt_number, len(odt))
    for number, odts in enumerate(plans):
        event = lists[number][0]
        for odt_number, odt in enumerate(odts):
            if not odt:
                continue  # the timestamp alone
            command(Cmd.SET_DAQ_PTR, 0, *struct.pack("<H", number), odt_number, 0)
            for entry in odt:
                command(Cmd.WRITE_DAQ, 0xFF, entry.dtype.size, 0, *struct.pack("<I", entry.address))
        command(Cmd.SET_DAQ_LIST_MODE, MODE_TIMESTAMP, *struct.pack("<HH", number, event), 1, 0)
        command(Cmd.START_STOP_DAQ_LIST, 2, *struct.pack("<H", number))
    command(Cmd.START_STOP_SYNCH, 1)


def _counting(send: Any, sent: list[tuple[int, bytes]]) -> Any:
    def counted(frame: Any, timeout: float | None = None) -> None:
        sent.append((frame.arbitration_id, bytes(frame.data)))
        send(frame, timeout)

    return counted


def daq_cost(seconds: float) -> dict[str, dict[str, float]]:
    """Per case: the ECU step's median and p99 time, its share of the period, the XCP slave's part
    of it (sampling, packing), the DAQ frames per second and the bus load they add (in % of the
    bus: without stuff bits, with their own (classic only) and at worst), and the loop's other
    frames per second and their load with their own stuff bits (classic, 500 kbit/s), all of them
    and the control traffic alone (without ``EVALUATION_FRAMES``)."""
    database = load_database()
    evaluation_ids = {database.get_message_by_name(name).frame_id for name in EVALUATION_FRAMES}
    report: dict[str, dict[str, float]] = {}
    for name, (fd, lists) in CASES.items():
        measured = _measure(fd, lists, seconds)
        report[name] = _case_report(measured, fd, seconds, evaluation_ids)
    return report


@dataclass
class _Measured:
    """One case's loop: the ECU step's and the XCP slave's times, every frame sent."""

    step_durations_s: list[float]
    xcp_durations_s: list[float]
    sent: list[tuple[int, bytes]]
    daq_id: int
    period_s: float


def _timed(call: Any, durations: list[float]) -> Any:
    def timed(*args: Any) -> Any:
        started = time.perf_counter()
        result = call(*args)
        durations.append(time.perf_counter() - started)
        return result

    return timed


def _measure(fd: bool, lists: Any, seconds: float) -> _Measured:
    from etv_hil.tools.testing.loop import HilLoop

    loop = HilLoop()
    node = loop._backend.ecu  # type: ignore[union-attr]  # the in-process loop's ECU node
    if fd:  # the in-process loop's ECU speaks classic XCP: give it its CAN FD slave
        from etv_hil.ecu.xcp.stack import EcuXcp

        node.xcp = EcuXcp(loop.calibration, fd=True)
    measured = _Measured([], [], [], node.xcp.daq_id, loop.period_s)
    try:
        if lists:
            slave = node.xcp.slave
            _configure(lambda data, slave=slave: slave.handle(data, 0)[0], slave.max_dto, lists)
        node.step = _timed(node.step, measured.step_durations_s)
        node.xcp.after_step = _timed(node.xcp.after_step, measured.xcp_durations_s)
        for bus in loop._backend._buses:  # type: ignore[union-attr]  # every node's frames
            bus.send = _counting(bus.send, measured.sent)
        loop.advance(seconds)
    finally:
        loop.close()
    return measured


def _case_report(measured: _Measured, fd: bool, seconds: float, evaluation_ids: set[int]) -> dict[str, float]:
    stats, xcp = percentiles(measured.step_durations_s), percentiles(measured.xcp_durations_s)
    daq = [data for identifier, data in measured.sent if identifier == measured.daq_id]
    others = [(identifier, data) for identifier, data in measured.sent if identifier != measured.daq_id]
    if fd:
        load = sum(fd_frame_time_s(len(d), False) for d in daq) / seconds
        stuffed = math.nan  # the data phase's stuff bits: not computed
        worst = sum(fd_frame_time_s(len(d), True) for d in daq) / seconds
    else:
        load = sum(classic_frame_bits(len(d))[0] for d in daq) / seconds / NOMINAL_BIT_RATE
        stuffed = sum(classic_frame_stuffed_bits(measured.daq_id, d) for d in daq) / seconds
        stuffed /= NOMINAL_BIT_RATE
        worst = sum(classic_frame_bits(len(d))[1] for d in daq) / seconds / NOMINAL_BIT_RATE
    loop_load = sum(classic_frame_stuffed_bits(i, d) for i, d in others) / seconds / NOMINAL_BIT_RATE
    control = [(i, d) for i, d in others if i not in evaluation_ids]
    control_load = sum(classic_frame_stuffed_bits(i, d) for i, d in control) / seconds / NOMINAL_BIT_RATE
    return {
        "step_median_s": stats["median_s"],
        "step_p99_s": stats["p99_s"],
        "step_p99_fraction_of_period": stats["p99_s"] / measured.period_s,
        "xcp_median_s": xcp["median_s"],
        "xcp_p99_s": xcp["p99_s"],
        "daq_frames_per_s": len(daq) / seconds,
        "bus_load_pct": 100 * load,
        "bus_load_stuffed_pct": 100 * stuffed,
        "bus_load_worst_pct": 100 * worst,
        "loop_frames_per_s": len(others) / seconds,
        "loop_bus_load_stuffed_pct": 100 * loop_load,
        "control_frames_per_s": len(control) / seconds,
        "control_bus_load_stuffed_pct": 100 * control_load,
    }


def format_lines(report: dict[str, dict[str, float]]) -> list[str]:
    """The bench's lines for ``daq_cost``."""
    lines = []
    for name, case in report.items():
        own = case["bus_load_stuffed_pct"]
        stuffed = "" if math.isnan(own) else f"{own:.1f} % with its stuff bits, "
        lines.append(
            f"  XCP DAQ {name:<34} step {case['step_median_s'] * 1e6:6.1f} us median, "
            f"{case['step_p99_s'] * 1e6:7.1f} us p99 (XCP {case['xcp_median_s'] * 1e6:5.1f} / "
            f"{case['xcp_p99_s'] * 1e6:6.1f} us); {case['daq_frames_per_s']:5.0f} frames/s = "
            f"{case['bus_load_pct']:5.1f} % of the bus ({stuffed}{case['bus_load_worst_pct']:.1f} % at "
            f"worst); the loop's own {case['loop_frames_per_s']:.0f} frames/s "
            f"{case['loop_bus_load_stuffed_pct']:.1f} %, its control frames "
            f"{case['control_frames_per_s']:.0f}/s {case['control_bus_load_stuffed_pct']:.1f} %"
        )
    return lines


def _bus_request(bus: Any, command_id: int, response_id: int) -> Callable[[bytes], bytes]:
    """A master's command over a python-can bus: the slave's next response, within 2 s."""
    import can

    def request(data: bytes) -> bytes:
        bus.send(can.Message(arbitration_id=command_id, data=data, is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while (left := deadline - time.monotonic()) > 0:
            frame = bus.recv(left)
            if frame is not None and frame.arbitration_id == response_id:
                return bytes(frame.data)
        raise RuntimeError(f"the ECU's XCP slave did not answer {data.hex()} within 2 s")

    return request


def realtime_daq(seconds: float, folder: Path) -> dict[str, dict[str, object]]:
    """The ECU as a real-time process (on its own clock, the plant and the bench beside it on an
    embedded hub, the bench's square-wave scenario) without DAQ and with the classic lists
    (``HOT_1MS`` at 1 ms, ``SLOW_10MS`` at 10 ms), which a master on the hub sets up through the
    slave's commands as soon as the processes run: per case the ECU's steps, deadline misses,
    loop latency, CPU share of a core and the DTOs the slave sent."""
    from etv_hil.tools.runs.processes import run_processes
    from etv_hil.tools.runtime.bus import open_bus
    from etv_hil.tools.testing.xcp import embedded_hub

    database = load_database()
    command_id, response_id = (
        database.get_message_by_name(n).frame_id for n in ("XCP_Command", "XCP_Response")
    )
    report: dict[str, dict[str, object]] = {}
    for name, lists in (
        ("none", []),
        ("classic_5_at_1ms_20_at_10ms", CASES["classic_5_at_1ms_20_at_10ms"][1]),
    ):
        case_folder = folder / f"realtime-xcp-{name}"
        case_folder.mkdir(parents=True, exist_ok=True)
        with embedded_hub(case_folder) as settings:

            def configure(_pids: dict[str, int], lists: list[Any] = lists, settings: Any = settings) -> None:
                if not lists:
                    return
                master = open_bus(settings)
                try:  # then the master leaves (the DAQ runs on): no reader of every frame beside the bench
                    _configure(_bus_request(master, command_id, response_id), 8, lists)
                finally:
                    master.shutdown()

            result = run_processes(
                bench_scenario(seconds),
                "realtime",
                case_folder / "run",
                bus=settings,
                lock_to_sensor=False,
                on_started=configure,
            )
        ecu: Any = result.metrics["process_statistics"]["ECU"]  # type: ignore[index]
        misses, steps = int(ecu["deadline_misses"]), int(ecu["steps"])
        report[name] = {
            "ecu_steps": steps,
            "deadline_misses": misses,
            "deadline_miss_pct": 100.0 * misses / max(misses + steps, 1),
            "loop_latency": ecu["loop_latency"],
            "cpu_fraction_of_core": ecu.get("cpu_fraction_of_core"),
            "xcp": ecu.get("xcp"),
        }
    return report
