"""Benchmarks: each bench_*.py exposes run() -> dict (see benchmarks/run.py)."""
