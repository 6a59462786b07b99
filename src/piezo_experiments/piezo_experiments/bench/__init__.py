"""``make bench``: the benchmarks of the positioning graph (see :mod:`piezo_experiments.bench.cli`)."""
