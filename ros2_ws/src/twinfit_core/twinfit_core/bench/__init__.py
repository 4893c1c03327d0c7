"""Benchmarks run by ``twinfit bench`` / ``make bench`` (one module per area)."""
