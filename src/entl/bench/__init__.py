"""Benchmarks (``entl bench <name> --json``): speed and memory figures, printed as JSON."""
