"""The bench's scenario: a square wave the FFTC (fixed point) follows, shared by the benchmark
(``tools.checks.benchmark``) and the XCP load check (``tools.checks.xcp_load``), which measure the
same real-time run with and without DAQ."""

from __future__ import annotations

from etv_hil.tools.testbench.scenario import Scenario, parse_scenario


def bench_scenario(duration_s: float) -> Scenario:
    """A 0.2 <-> 1.2 rad square wave at 1 Hz for ``duration_s``, seed 1."""
    text = (
        f'name = "bench"\nduration_s = {duration_s}\nseed = 1\n[reference]\nkind = "square"\nlow_rad = 0.2\n'
        f'high_rad = 1.2\nfrequency_hz = 1.0\n[controller]\nname = "fftc"\narith = "fixed"\n'
    )
    return parse_scenario(text, "<bench>")
