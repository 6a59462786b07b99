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
os.environ["ROS_DOMAIN_ID"] = os.environ.get("PIEZO_TEST_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("PYTHONUNBUFFERED", "1")


@pytest.fixture
def test_node():
    from graph_helpers import TestNode

    node = TestNode()
    yield node
    node.close()
