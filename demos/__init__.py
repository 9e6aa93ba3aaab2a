"""The demos: the whole system on one machine, started, driven, recorded and judged.

``flexbridge demo`` and its bimanual form, and the one home of the child-process helpers
(:mod:`.procs`) the demos, the benchmarks and the process tests share.
"""
