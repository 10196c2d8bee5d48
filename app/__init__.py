"""Orchestration: the CLI, config loading, stage runners, reports and benchmarks."""
