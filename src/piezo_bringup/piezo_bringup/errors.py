"""The run layer's two errors: a graph that could not start or died, and a graph that already runs."""

from __future__ import annotations

__all__ = ["GraphError", "GraphRunning"]


class GraphError(RuntimeError):
    """A node could not be started, configured or activated, or died."""


class GraphRunning(GraphError):
    """A graph already runs in this domain and namespace."""
