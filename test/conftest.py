"""Graph-level test session: DDS on loopback, a ROS_DOMAIN_ID of its own."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

# Before any rclpy context exists: these machines may send traffic only to loopback, and
# concurrent test sessions must not hear each other.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
# A leased id (a flock held for this process's life): two suites on one machine, or two xdist
# workers, never share a domain and so never refuse each other as "a second graph".
if os.environ.get("PIEZO_TEST_DOMAIN_ID"):
    os.environ["ROS_DOMAIN_ID"] = os.environ["PIEZO_TEST_DOMAIN_ID"]
else:
    from piezo_waveform.claim import lease_domain_id

    _DOMAIN_LEASE = lease_domain_id(1, 100)
    os.environ["ROS_DOMAIN_ID"] = str(_DOMAIN_LEASE.domain_id)
os.environ.setdefault("PYTHONUNBUFFERED", "1")


@pytest.fixture
def test_node():
    from graph_helpers import TestNode

    node = TestNode()
    yield node
    node.close()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """On a failure, the tail of every process log the test wrote under its tmp_path goes into the report.

    CI keeps only the printed output: without this, a node's own account of a failure (a fault, an
    underrun, a traceback) is lost with the temporary directory.
    """
    report = yield
    tmp = item.funcargs.get("tmp_path") if hasattr(item, "funcargs") else None
    if report.failed and call.when == "call" and tmp is not None:
        for log in sorted(Path(tmp).rglob("*.log")):
            lines = log.read_text(errors="replace").splitlines()
            report.sections.append((f"log {log.relative_to(tmp)} (last 40 lines)", "\n".join(lines[-40:])))
    return report
