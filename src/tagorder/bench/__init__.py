"""Benchmarks: accuracy (MobiTagbot's evaluation), STPP's evaluation, speed, loading."""
