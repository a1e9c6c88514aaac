"""The CPU cores this process may use (its affinity, where the platform tells it)."""

from __future__ import annotations

import os


def cores() -> int:
    """CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
