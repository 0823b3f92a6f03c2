"""``etv-hil soak --hub`` end to end, small: the hub it starts survives the attack and says so."""

from __future__ import annotations

from etv_hil.tools.checks.hub_soak import format_hub_report, run_hub_soak


def test_the_hub_soak_counts_every_reset_drops_the_stalled_reader_and_finds_no_crash():
    report = run_hub_soak(resets=100, rate_per_s=1000.0)
    assert report["crashes"] == 0 and report["pings_lost"] == 0
    assert report["connections_reset"] == 100 and report["stalled_reader_dropped"]
    assert report["hub_counts"]["dropped_slow"] == 1  # the stalled reader, and no one else
    assert report["round_trip_without_attack"]["count"] and report["round_trip_under_attack"]["count"]
    assert "p99 ratio" in format_hub_report(report)
