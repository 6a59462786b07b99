"""``piezo-experiment table3`` and ``report``: the paper's Table 3 through the graph, and its fidelity.

- :mod:`.tables`: assembling the table from runs, CSV and Markdown (pure);
- :mod:`.fidelity`: the fidelity criteria against the paper, as a table of rules (pure);
- :mod:`.sweep`: running (or reusing) the 44 runs, results.json;
- :mod:`.commands`: the two subcommands (and ``table3 --ilc``).
"""
