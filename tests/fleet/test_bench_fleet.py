"""``uvd bench fleet`` at a small N: the JSON contract, and that the samples arrive through
the real router and dashboard (behaviour, not speed: the figures are docs/benchmarks.md's)."""

from __future__ import annotations

import json
import math

import pytest

from app.fleet.bench import bench_fleet

KEYS = {
    "n", "rate_hz", "seconds", "sent", "received", "lost",
    "p50_ms", "p99_ms", "router_cpu_pct", "dashboard_cpu_pct",
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.timing
def test_bench_fleet_small(capsys: pytest.CaptureFixture[str]) -> None:
    res = json.loads(json.dumps(bench_fleet(ns=(3,), seconds=2.0, tls=(False, True))))
    assert [c["tls"] for c in res["cases"]] == [False, True]
    for c in res["cases"]:
        assert KEYS <= c.keys()
        assert c["n"] == 3 and c["rate_hz"] == 20.0 and c["seconds"] > 1.5
        assert c["sent"] >= 3 * 30  # 3 robots, about 40 rounds each in the window
        assert c["received"] + c["lost"] == c["sent"]
        assert c["received"] >= 0.9 * c["sent"]  # arrive: loss is for the table, not a gate
        assert 0 < c["p50_ms"] <= c["p99_ms"] and math.isfinite(c["p99_ms"])
        assert c["router_cpu_pct"] > 0 and c["dashboard_cpu_pct"] > 0


@pytest.mark.fast
def test_bench_fleet_is_a_choice() -> None:
    from app.cli import build_parser

    args = build_parser().parse_args(["bench", "fleet", "--json"])
    assert args.what == "fleet" and args.json
