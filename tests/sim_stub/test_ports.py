"""Free-port pickers (sim_stub's for tests, ``fly --sim``'s) draw from the range they are given, so processes that
pick at once never hand out the same block; a malformed range is refused with what was expected."""

from __future__ import annotations

import pytest

from groundstation.errors import GroundStationError
from groundstation.headless import SIM_PORTS_ENV, free_udp_block
from sim_stub.ports import RANGE_ENV, free_port_blocks


def test_sim_stub_blocks_come_from_the_range_in_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(RANGE_ENV, "24000-24100")
    blocks = [free_port_blocks(4) for _ in range(5)]
    ports = [p for gcs, veh in blocks for base in (gcs, veh) for p in range(base, base + 4)]
    assert all(24000 <= p < 24100 for p in ports), blocks
    assert len(set(ports)) == len(ports)  # never handed out twice


def test_fly_sim_blocks_come_from_the_range_in_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(SIM_PORTS_ENV, "25000-25050")
    assert all(25000 <= free_udp_block(4) <= 25046 for _ in range(5))


@pytest.mark.parametrize("text", ["20000", "30000-20000", "80-90", "a-b"])
def test_a_malformed_range_is_refused_with_what_was_expected(monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    monkeypatch.setenv(RANGE_ENV, text)
    with pytest.raises(ValueError, match=f"{RANGE_ENV}=.*expected"):
        free_port_blocks(4)
    monkeypatch.setenv(SIM_PORTS_ENV, text)
    with pytest.raises(GroundStationError, match=f"{SIM_PORTS_ENV}=.*expected LOW-HIGH"):
        free_udp_block(4)
