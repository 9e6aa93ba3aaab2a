"""Benchmarks, run with ``make bench`` (``python -m bench``); results print as tables."""
