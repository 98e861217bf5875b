"""Benchmark scripts, one per area: ``python -m singleshot6d.benchmarks.<area>`` prints a table."""
