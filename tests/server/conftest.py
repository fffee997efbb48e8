"""Snapshots shared with the TUI tests."""

from tests.tui.conftest import in_formation  # noqa: F401 - a fixture
