"""The benchmarks' helper programs, each a process (``python -m bench.programs.NAME``)."""
