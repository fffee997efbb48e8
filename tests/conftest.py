"""Suite-wide collection order: the real-time tiers (flights, TUI and station-process tests, which wait on the
clock) first, so that xdist's workers start the long flights at once and the short tests fill in around them,
instead of a tail of flights at the end."""

from __future__ import annotations

from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REAL_TIME_FIRST = ("flight", "tui", "server")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def real_time_first(item: pytest.Item) -> int:
        parts = item.path.resolve().relative_to(HERE).parts
        return 0 if len(parts) > 1 and parts[0] in REAL_TIME_FIRST else 1

    items.sort(key=real_time_first)
