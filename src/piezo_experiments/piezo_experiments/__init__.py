"""The paper's experiments through the node graph, their figures, and the benchmarks (nothing imports this package)."""
