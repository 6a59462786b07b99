"""The per-node table of ``make bench``: its structure, and that it measured a streaming chain.

Timings never decide a test here: only that every figure is a positive, finite number of
microseconds, that the parts lie within their total, and that every node put out one block per
block it was timed on.
"""

import math

import pytest
from piezo_experiments.bench.node_costs import NODES, SECTIONS, TABLE_HEADERS, node_costs, table_rows
from piezo_experiments.bench.report import render

BLOCKS = (256, 1024)


@pytest.fixture(scope="module")
def costs():
    return node_costs(BLOCKS, sample_rate_hz=50_000.0, signal_s=0.2, repeats=2, timeout_s=300.0)


def test_every_node_and_block_size_has_finite_positive_figures(costs):
    assert costs["sample_rate_hz"] == 50_000.0 and costs["repeats"] == 2
    assert sorted(costs["by_block"]) == sorted(str(b) for b in BLOCKS)
    for block, by_node in costs["by_block"].items():
        assert sorted(by_node) == sorted([*NODES, "relay"])
        for name, row in by_node.items():
            for key in ("total_us", "median_us", "glue_us", "wakeup_us", *(f"{s}_us" for s in SECTIONS)):
                assert math.isfinite(row[key]), (block, name, key)
            assert row["total_us"] > 0 and row["median_us"] >= row["total_us"] and row["wakeup_us"] > 0
            # The parts are timed inside the callbacks of the same pass: none exceeds the total.
            assert 0 <= row["core_us"] <= row["total_us"]
            assert row["glue_us"] == pytest.approx(row["total_us"] - row["core_us"])
            assert row["intake_us"] + row["message_us"] + row["diagnostics_us"] <= row["glue_us"] + 1e-9
        for name in NODES:
            assert by_node[name]["core_us"] > 0 and by_node[name]["intake_us"] > 0, name
            assert by_node[name]["message_us"] > 0, name
        # The relay has no kernel, no intake and no diagnostics.
        relay = by_node["relay"]
        assert relay["core_us"] == relay["intake_us"] == relay["diagnostics_us"] == 0


def test_every_node_streamed_one_block_per_block_timed(costs):
    for by_node in costs["by_block"].values():
        for name, row in by_node.items():
            assert row["blocks"] >= 20
            assert row["published"] == row["blocks"], name


def test_table_rows_and_bench_md(costs):
    rows = table_rows(costs)
    assert len(rows) == len(BLOCKS) * len(NODES)
    assert [(r[0], r[1]) for r in rows] == [(b, n) for b in BLOCKS for n in NODES]
    for r in rows:
        assert len(r) == len(TABLE_HEADERS)
        assert all(isinstance(v, float) and math.isfinite(v) and v >= 0 for v in r[2:])
        by_node = costs["by_block"][str(r[0])]
        assert r[8] == round(by_node["relay"]["total_us"], 1)
        assert r[11] == round(by_node["relay"]["wakeup_us"], 1)
    text = render({"node_costs": costs})
    assert "CPU per block of each node's block path" in text
    assert "| " + " | ".join(TABLE_HEADERS) + " |" in text
    assert "| 1024 | tube_sim | " in text and "| 256 | feedforward | " in text


def test_a_failed_measurement_is_reported_not_raised():
    text = render({"node_costs": {"error": "node costs failed (1): boom"}})
    assert "CPU per block per node: not measured (node costs failed (1): boom)" in text
