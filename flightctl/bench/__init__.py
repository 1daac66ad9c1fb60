"""Benchmarks run by ``flightctl bench`` (speed and real-time targets are measured here, not in
timed unit tests)."""
