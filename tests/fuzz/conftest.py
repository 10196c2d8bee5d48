"""The fuzz suite (issue 17): hypothesis over every input uvd reads, and over the controller
simulator's ports. Bounded: each property has a fixed number of examples and a deadline per
example, and the ``derandomize`` profile makes a run repeatable (seeded, no database)."""

from __future__ import annotations

from hypothesis import HealthCheck, settings

settings.register_profile(
    "uvd-fuzz",
    derandomize=True,
    database=None,
    deadline=5000,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
settings.load_profile("uvd-fuzz")
