"""The benchmarks' helper programs, each run as a process of its own (``python FILE``)."""
