"""Benchmarks and the demo: scripts that print measured numbers (never run as tests)."""
