"""The in-flight link delay judgement (groundstation.engine.link_delay): loss-sized windows, the second fastest probe,
and the slow-link failsafe it feeds."""

from __future__ import annotations

import dataclasses

import numpy as np

from groundstation.engine.failsafe import FailsafeMonitor
from groundstation.engine.link_delay import MAX_WINDOW, LinkDelayMonitor
from groundstation.mission.convert import flight_plan
from groundstation.mission.loader import load_mission
from tests.flight.harness import MISSIONS
from tests.station.test_failsafe import tel

RATE_HZ = 20.0


def fed(loss: float, seconds: float = 10.0, *, late_s: float = 0.0) -> LinkDelayMonitor:
    """A monitor of vehicle 1 whose position stream lost ``loss`` of its positions over ``seconds`` (one tick per
    position period), and whose last ``late_s`` of positions are still on the way (a delay that stepped up)."""
    monitor = LinkDelayMonitor([1], RATE_HZ)
    rng = np.random.default_rng(0)
    received = 0
    base = tel(1, at_s=0.0)
    for k in range(int(seconds * RATE_HZ) + 1):
        t = k / RATE_HZ
        if rng.random() >= loss and t < seconds - late_s:
            received += 1
        monitor.observe(t, {1: dataclasses.replace(base, positions_received=received)})
    return monitor


def test_the_window_grows_with_the_links_loss_and_nothing_is_judged_before_it_is_full() -> None:
    clean, lossy, bad = fed(0.0, 20.0), fed(0.1, 20.0), fed(0.2, 20.0)  # the window holds its last 10 s
    assert clean.window(1) == 5 and 10 <= lossy.window(1) <= 18 and bad.window(1) == MAX_WINDOW
    assert LinkDelayMonitor([1], RATE_HZ).window(1) == MAX_WINDOW  # loss not measured yet: the widest window
    for trip in (0.6, 0.6, 0.6, 0.6):
        clean.probed(1, trip)
    assert clean.delay_s(1) is None
    clean.probed(1, 0.01)
    assert clean.delay_s(1) == (0.3, 5)  # one fast answer is not enough: the second fastest counts


def test_a_delay_stepping_up_does_not_read_as_loss() -> None:
    assert fed(0.0, late_s=0.3).window(1) == fed(0.0).window(1)


def test_a_slow_follower_is_dropped_and_a_slow_leader_makes_all_hold() -> None:
    m = load_mission(MISSIONS / "survey-line.yaml")
    monitor = FailsafeMonitor(flight_plan(m), [1, 2, 3, 4], {1, 2, 3})
    streaming = {1, 2, 3, 4}
    assert monitor.slow_links({4: (0.19, 5)}, 0.2, streaming) == []
    (drop,) = monitor.slow_links({4: (0.31, 5)}, 0.2, streaming)
    assert drop.kind == "drop" and "vehicle 4 link delay 0.31 s" in drop.text and "held" in drop.text
    (hold,) = monitor.slow_links({1: (0.31, 5), 4: (0.31, 5)}, 0.2, {1, 2, 3})
    assert hold.kind == "hold_all" and "vehicle 1" in hold.text and "all vehicles hold" in hold.text


def test_a_lossy_links_window_stays_wide_through_a_lucky_streak() -> None:
    """10 % loss, then 5 s in which nothing happened to be lost (Monte Carlo rtl trial 35: the window fell to 5
    probes and a good vehicle was dropped as slow): the window stays the lossy link's for LOSS_WINDOW_S."""
    lossy = fed(0.1).window(1)
    monitor = fed(0.1)
    base = tel(1, at_s=0.0)
    received = monitor._counts[1][-1][1]
    for k in range(1, int(5.0 * RATE_HZ) + 1):
        received += 1
        monitor.observe(10.0 + k / RATE_HZ, {1: dataclasses.replace(base, positions_received=received)})
    assert monitor.loss(1) < 0.02  # the streak's half reads as no loss
    assert monitor.window(1) >= lossy >= 10
