"""Test tiers by directory: a directory's conftest marks its tests (``pytest -m fast`` runs the fast tier)."""

from __future__ import annotations

from collections.abc import Callable, Collection
from pathlib import Path

import pytest


def marking(conftest: str, marker: str, files: Collection[str] = (),
            leave_out: Collection[str] = ()) -> Callable[[list[pytest.Item]], None]:  # fmt: skip
    """A ``pytest_collection_modifyitems`` hook giving ``marker`` to the tests of ``conftest``'s directory (and
    below), or only to those in ``files`` (names in that directory) when given, except the test functions named in
    ``leave_out`` (a name with its parameters, ``test_x[2]``, leaves out that case only)."""
    here = Path(conftest).resolve().parent

    def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
        for item in items:
            path = item.path.resolve()
            if item.name in leave_out or getattr(item, "originalname", item.name) in leave_out:
                continue
            if path.is_relative_to(here) and (not files or (path.parent == here and path.name in files)):
                item.add_marker(marker)

    return pytest_collection_modifyitems
