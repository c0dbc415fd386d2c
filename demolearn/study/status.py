"""A run's state, as the results store keeps it in `runs.status`."""

from __future__ import annotations

from enum import StrEnum


class RunStatus(StrEnum):
    """The values are the strings stored (and the schema's CHECK), in the order status lines count them."""

    DONE = "done"
    RUNNING = "running"
    """Handed to an executor (it may still be queued there)."""
    PENDING = "pending"
    FAILED = "failed"
