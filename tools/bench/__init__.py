"""Benchmarks, `python -m tools.bench <name>` (see __main__.py)."""
