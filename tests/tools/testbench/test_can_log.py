"""The bench's block BLF writer against python-can's own, frame by frame."""

from __future__ import annotations

import random

import can
import pytest
from etv_hil.tools.testbench.can_log import BlockBlfWriter


def _frames(count: int, seed: int) -> list[can.Message]:
    rng = random.Random(seed)
    frames = []
    for _ in range(count):
        kind = rng.random()
        extended = rng.random() < 0.2
        frame = can.Message(
            arbitration_id=rng.randrange(1 << 29 if extended else 1 << 11),
            is_extended_id=extended,
            data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
            is_rx=rng.random() < 0.7,
            channel=rng.choice([None, 0, 1, "can0", "vcan2"]),
        )
        if kind < 0.02:
            frame = can.Message(arbitration_id=frame.arbitration_id, is_error_frame=True, is_rx=frame.is_rx)
        elif kind < 0.04:
            frame = can.Message(
                arbitration_id=frame.arbitration_id,
                is_fd=True,
                bitrate_switch=rng.random() < 0.5,
                data=bytes(rng.randrange(256) for _ in range(rng.choice([12, 24, 64]))),
            )
        elif kind < 0.06:
            frame = can.Message(
                arbitration_id=frame.arbitration_id, is_remote_frame=True, dlc=rng.randrange(9)
            )
        frames.append(frame)
    return frames


@pytest.mark.parametrize(("count", "start_s", "block"), [(1, 0.0, 1), (9000, 0.0, 700), (6000, 1.7e9, 4096)])
def test_the_block_writer_writes_python_cans_bytes(tmp_path, count, start_s, block):
    """Across container boundaries, with FD, error, remote and extended frames among classic ones,
    on simulated and on wall-clock time: the file is python-can's byte for byte."""
    frames = _frames(count, seed=count)
    stamps = [start_s + k * 1e-3 + (k % 3) * 1e-6 for k in range(count)]
    reference = can.BLFWriter(str(tmp_path / "reference.blf"))
    for frame, stamp in zip(_frames(count, seed=count), stamps, strict=True):
        frame.timestamp = stamp
        reference.on_message_received(frame)
    reference.stop()
    blocks = BlockBlfWriter(str(tmp_path / "blocks.blf"))
    for first in range(0, count, block):
        blocks.write_frames(frames[first : first + block], stamps[first : first + block])
    blocks.stop()
    assert (tmp_path / "blocks.blf").read_bytes() == (tmp_path / "reference.blf").read_bytes()
    read = list(can.BLFReader(str(tmp_path / "blocks.blf")))
    assert len(read) == count
