"""Fixtures of the piezo_waveform tests that need rclpy: a context of their own."""

from __future__ import annotations

import pytest
import rclpy
from piezo_waveform.claim import lease_domain_id
from rclpy.context import Context


@pytest.fixture
def context(monkeypatch):
    """An rclpy context on a leased domain id (101..200, clear of the graph tests' 1..100), DDS on loopback."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    lease = lease_domain_id(101, 200)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=lease.domain_id)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
        lease.release()
