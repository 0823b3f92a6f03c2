"""Size of the generated control task built for a Cortex-M4 (when Debian's gcc-arm-none-eabi is there).

``.text``/``.data``/``.bss`` of the algorithm and of the calibration table from ``arm-none-eabi-size``,
and the worst-case stack of ``etv_fftc_step``: the deepest path through GCC's call graph with each
function's frame (``-fcallgraph-info=su``). The runtime library's helpers (64-bit division,
``memset``) are not in that graph; their frames are a few words.
"""

from __future__ import annotations

import functools
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from etv_hil.ecu.calibration import EcuCalibration
from etv_hil.ecu.firmware.generate import firmware_sources

ARM_GCC = "arm-none-eabi-gcc"
ARM_SIZE = "arm-none-eabi-size"
M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2", "-std=c99", "-ffreestanding")
UNITS = {"code": "etv_fftc.c", "table": "etv_fftc_calibration.c"}


def worst_stack_bytes(call_graph: str, root: str) -> int:
    """The largest sum of frames on a call path from ``root`` in a VCG call graph of GCC."""
    frames = {
        title: int(size)
        for title, size in re.findall(r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes', call_graph)
    }
    callees: dict[str, set[str]] = {}
    for source, target in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', call_graph):
        callees.setdefault(source, set()).add(target)

    @functools.cache
    def deepest(title: str) -> int:
        # the law has no recursion, so the graph is acyclic
        return frames.get(title, 0) + max((deepest(c) for c in callees.get(title, ())), default=0)

    return deepest(root)


def cortex_m4_size(calibration: EcuCalibration) -> dict[str, int] | None:
    """Bytes of the Cortex-M4 build, or None without the cross compiler."""
    if shutil.which(ARM_GCC) is None or shutil.which(ARM_SIZE) is None:
        return None
    with tempfile.TemporaryDirectory() as folder_name:
        folder = Path(folder_name)
        for name, text in firmware_sources(calibration).items():
            (folder / name).write_text(text)
        command = [ARM_GCC, *M4_FLAGS, "-fstack-usage", "-fcallgraph-info=su", "-c", *UNITS.values()]
        subprocess.run(command, cwd=folder, check=True, capture_output=True)
        objects = [Path(unit).with_suffix(".o").name for unit in UNITS.values()]
        sizes = subprocess.run([ARM_SIZE, *objects], cwd=folder, check=True, capture_output=True, text=True)
        report: dict[str, int] = {}
        for part, line in zip(UNITS, sizes.stdout.splitlines()[1:], strict=True):
            text, data, bss = (int(field) for field in line.split()[:3])
            report |= {f"{part}_text_bytes": text, f"{part}_data_bytes": data, f"{part}_bss_bytes": bss}
        graph = (folder / "etv_fftc.ci").read_text()
        report["step_stack_bytes"] = worst_stack_bytes(
            graph, "etv_fftc_step"
        )  # a public function has no file prefix
    return report
