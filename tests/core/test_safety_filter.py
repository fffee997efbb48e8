"""The predictive safety filter: untouched when far, exact least-squares projection, NaN-proof, and closed-loop
encounters against a PX4-like truth (nonlinear model with the acceleration clamp, 100-300 ms round-trip
latency that differs per vehicle, 0.2 m/s RMS velocity and 0.05 m position estimate errors)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from groundstation.core.apf import Obstacles
from groundstation.core.limits import Geofence
from groundstation.core.safety import MovingBodies, SafetyFilter, predicted_closest_approach
from groundstation.core.vehicle_model import PX4State, VehicleModel, step_px4

DT = 0.05  # filter tick (20 Hz)
H = 0.005  # truth integration step
MIN_SEP = 1.5
FILTER_MODEL = VehicleModel(latency_s=0.2)  # the filter assumes the middle of the 0.1-0.3 s round trip
TRUTH = VehicleModel()


def _square(half: float) -> Geofence:
    return Geofence(polygon_ne_m=np.array([[-half, -half], [half, -half], [half, half], [-half, half]]))


def fly(
    rng: np.random.Generator,
    pos0: np.ndarray,
    vel0: np.ndarray,
    aim,
    speed: np.ndarray,
    *,
    obstacles: Obstacles | None = None,
    fence: Geofence | None = None,
    others: np.ndarray | None = None,
    duration_s: float = 4.0,
    use_filter: bool = True,
    vel_noise: float = 0.2,
    pos_noise: float = 0.05,
) -> dict:
    """Closed loop: every DT the (delayed, noisy) measurements go to the filter with desired commands of
    ``speed`` toward ``aim(measured positions)``; the truth (``step_px4``) sees each command after its own uplink
    delay + PX4's dead time. Returns the true minimum pair distance, obstacle and fence clearance."""
    n = pos0.shape[0]
    steps = round(duration_s / H)
    sub = round(DT / H)
    up = np.round(rng.uniform(0.05, 0.2, n) / H).astype(int) + round(TRUTH.dead_time_s / H)
    down = np.round(rng.uniform(0.05, 0.1, n) / H).astype(int)
    s = PX4State.cruise(TRUTH, pos0, vel0)
    cmd = np.empty((steps + 1, n, 2))  # command in force at the station per truth step
    hist_p = np.empty((steps + 1, n, 2))
    hist_v = np.empty((steps + 1, n, 2))
    filt = SafetyFilter(n, FILTER_MODEL, DT, min_separation_m=MIN_SEP, obstacles=obstacles, fence=fence)
    bodies = None
    if others is not None:
        bodies = MovingBodies(others, np.zeros_like(others), np.full(others.shape[0], 0.5))
    ou_v = np.zeros((n, 2))
    ou_p = np.zeros((n, 2))
    cols = np.arange(n)
    out = {"sep": np.inf, "obs": np.inf, "fence": np.inf, "others": np.inf, "modified": 0, "infeasible": 0}
    u = vel0.copy()
    for k in range(steps):
        hist_p[k], hist_v[k] = s.pos_ne_m, s.vel_ne_mps
        if k % sub == 0:
            j = np.maximum(k - down, 0)
            a, b = np.exp(-DT / 0.5), np.exp(-DT / 1.0)
            ou_v = a * ou_v + np.sqrt(1 - a * a) * vel_noise * rng.normal(size=(n, 2))
            ou_p = b * ou_p + np.sqrt(1 - b * b) * pos_noise * rng.normal(size=(n, 2))
            meas_p = hist_p[j, cols] + ou_p
            meas_v = hist_v[j, cols] + ou_v
            to = aim(meas_p) - meas_p
            u_des = speed[:, None] * to / np.maximum(np.linalg.norm(to, axis=1, keepdims=True), 1e-9)
            if use_filter:
                r = filt(meas_p, meas_v, u_des, bodies)
                u = r.u_ne_mps
                out["modified"] += int(r.modified.sum())
                out["infeasible"] += int(not r.feasible)
            else:
                u = u_des
        cmd[k] = u
        sp = np.where((k - up >= 0)[:, None], cmd[np.maximum(k - up, 0), cols], vel0)
        step_px4(TRUTH, s, sp, H)
    hist_p[steps] = s.pos_ne_m
    zc = hist_p[1:, :, 0] + 1j * hist_p[1:, :, 1]  # (steps, n) true positions
    if n > 1:
        ii, jj = np.triu_indices(n, 1)
        out["sep"] = float(np.abs(zc[:, ii] - zc[:, jj]).min())
    if obstacles is not None and len(obstacles):
        clear = np.abs(zc[:, :, None] - obstacles.centers_c) - obstacles.collision_radius_m
        out["obs"] = float(clear.min())
    if fence is not None:
        out["fence"] = float(np.max(fence.polygon_ne_m) - np.abs(hist_p[1:]).max())
    if others is not None:
        oc = others[:, 0] + 1j * others[:, 1]
        out["others"] = float((np.abs(zc[:, :, None] - oc) - 0.5).min())
    return out


# -- properties ------------------------------------------------------------------------------------------------


def test_untouched_when_far() -> None:
    rng = np.random.default_rng(0)
    obstacles = Obstacles(np.array([[0.0, 60.0]]), np.array([3.0]), np.array([6.0]))
    f = SafetyFilter(6, FILTER_MODEL, DT, obstacles=obstacles, fence=_square(200.0))
    pos = np.array([[0.0, 0.0], [20, 0], [40, 0], [0, -20], [20, -20], [40, -20]])
    for _ in range(20):
        vel = rng.uniform(-2, 2, (6, 2))
        u_des = rng.uniform(-3, 3, (6, 2))
        r = f(pos, vel, u_des)
        assert np.array_equal(r.u_ne_mps, u_des)
        assert not r.modified.any() and r.feasible
        assert r.min_pair_distance_m > MIN_SEP and r.min_clearance_m > 10.0


def test_projection_equals_brute_force_least_squares_with_one_active_constraint() -> None:
    """Two vehicles closing: the filter's output equals scipy's SLSQP solution of min |u - u_des|^2 subject to
    the (single) barrier condition on the pair, evaluated with the filter's own linearisation."""
    f = SafetyFilter(2, FILTER_MODEL, DT, min_separation_m=MIN_SEP)
    pos = np.array([[0.0, 0.0], [7.0, 1.0]])
    vel = np.array([[2.5, 0.0], [-2.5, 0.0]])
    u_des = np.array([[3.0, 0.5], [-3.0, 0.2]])
    r = f(pos, vel, u_des)
    assert r.modified.all() and r.feasible and r.active_constraints == 1
    # the constraint, rebuilt independently of the solver: the barrier of the plan "u now, then the brake"
    z = f._z  # state used this tick (the filter propagates from it next call)
    zr = f._acl @ z
    p_ref = (f._cs @ zr).view(np.complex128)
    ub = (-(f._k @ z)).view(np.complex128)
    req = MIN_SEP + f.margin_m + f.intersample_m
    now = np.ascontiguousarray(z[0]).view(np.complex128)
    delta = p_ref[:, 0] - p_ref[:, 1]
    nrm = delta / np.abs(delta)
    h = np.abs(delta) - req
    h_now = min(h.min(), abs(now[0] - now[1]) - req)
    rows = f._q_ok

    def cons(x: np.ndarray) -> np.ndarray:
        uc = x.view(np.complex128)
        w = (uc[0] - ub[0]) - (uc[1] - ub[1])
        # rows divided by their sensitivity q (m per m/s): in m/s, well scaled for SLSQP
        return ((np.conj(nrm) * w).real - ((1 - f.gamma) * h_now - h) / np.where(rows, f._q, 1.0))[rows]

    sol = scipy.optimize.minimize(
        lambda x: np.sum((x - u_des.reshape(-1)) ** 2),
        u_des.reshape(-1),
        constraints=[{"type": "ineq", "fun": cons}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert sol.success
    np.testing.assert_allclose(r.u_ne_mps.reshape(-1), sol.x, atol=1e-5)
    # and the one active constraint is shared: equal and opposite changes
    change = r.u_ne_mps - u_des
    np.testing.assert_allclose(change[0], -change[1], atol=1e-9)


def test_nan_inputs_never_give_nan_commands() -> None:
    rng = np.random.default_rng(5)
    f = SafetyFilter(5, FILTER_MODEL, DT, obstacles=Obstacles(np.array([[5.0, 5.0]]), np.array([1.0]),
                                                              np.array([3.0])), fence=_square(30.0))
    pos = rng.uniform(-10, 10, (5, 2))
    for k in range(60):
        p = pos + rng.normal(scale=0.05, size=(5, 2))
        v = rng.normal(scale=1.0, size=(5, 2))
        u_des = rng.uniform(-4, 4, (5, 2))
        p[rng.random(5) < 0.3] = np.nan
        v[rng.random(5) < 0.3] = np.nan
        u_des[rng.random(5) < 0.2] = np.nan
        if k < 5:
            p[4] = np.nan  # vehicle 4 unknown at first
        others = MovingBodies(np.array([[np.nan, 0.0], [0.0, 3.0]]), np.array([[0.0, 0.0], [np.nan, 1.0]]),
                              np.array([1.0, 0.5]))
        r = f(p, v, u_des, others)
        assert np.isfinite(r.u_ne_mps).all()
        assert np.isfinite(r.brake_ne_mps).all()
        assert not np.isnan(r.min_pair_distance_m) and not np.isnan(r.min_clearance_m)
        if k < 5:
            assert r.unknown[4] and np.array_equal(r.u_ne_mps[4], [0.0, 0.0])
        pos = pos + 0.02 * np.nan_to_num(r.u_ne_mps)


def test_predicted_closest_approach_warns_before_a_breach() -> None:
    pos = np.array([[0.0, 0.0], [7.0, 0.0], [0.0, 30.0]])
    vel = np.array([[4.0, 0.0], [-4.0, 0.0], [0.0, 0.0]])
    d, pair = predicted_closest_approach(FILTER_MODEL, DT, pos, vel)
    assert pair == (0, 1) and d < MIN_SEP < 7.0  # 7 m apart now, but too close to brake in time
    d_slow, _ = predicted_closest_approach(FILTER_MODEL, DT, pos, vel / 4)
    assert d_slow > MIN_SEP
    f = SafetyFilter(3, FILTER_MODEL, DT)
    f(pos, vel, vel)
    d_f, pair_f = f.predicted_closest_approach()
    assert pair_f == (0, 1) and d_f < MIN_SEP


def test_a_pair_apart_in_altitude_is_still_separated_but_not_reported_as_closest() -> None:
    """Take-off layers: two vehicles 1 m apart horizontally, one above the other, are pushed apart as any pair,
    and the closest pair reported (what the separation failsafe acts on) is the closest of the others."""
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 6.0]])
    still = np.zeros((3, 2))
    apart = np.zeros((3, 3), dtype=bool)
    apart[0, 1] = apart[1, 0] = True
    r = SafetyFilter(3, FILTER_MODEL, DT, min_separation_m=MIN_SEP)(pos, still, still, apart=apart)
    assert r.u_ne_mps[1, 0] - r.u_ne_mps[0, 0] > 0.5  # they separate
    assert r.closest_pair in ((0, 2), (1, 2)) and r.min_pair_distance_m > 5.0
    plain = SafetyFilter(3, FILTER_MODEL, DT, min_separation_m=MIN_SEP)(pos, still, still)
    assert plain.closest_pair == (0, 1) and plain.min_pair_distance_m < MIN_SEP


# -- closed-loop encounters ---------------------------------------------------------------------------------


@pytest.mark.parametrize("speed", [3.0, 4.0, 5.0])
def test_head_on_at_full_speed_from_15_m(speed: float) -> None:
    worst = np.inf
    for seed in range(6):
        rng = np.random.default_rng(seed)
        pos0 = np.array([[0.0, 0.0], [15.0, rng.uniform(-0.3, 0.3)]])
        vel0 = np.array([[speed, 0.0], [-speed, 0.0]])
        out = fly(rng, pos0, vel0, lambda p: p[::-1], np.array([speed, speed]))
        worst = min(worst, out["sep"])
    assert worst >= MIN_SEP
    unfiltered = fly(np.random.default_rng(0), pos0, vel0, lambda p: p[::-1], np.array([speed, speed]),
                     use_filter=False)
    assert unfiltered["sep"] < MIN_SEP  # the scenario is a real threat


def _scenario(rng: np.random.Generator):
    """4-8 vehicles in a 70 m square fence with 1-2 obstacles, 3-5 m/s, each aimed at another vehicle (pursuit),
    an obstacle or a point beyond the fence; started in steady flight where a brake still fits."""
    half = 35.0
    while True:
        n = int(rng.integers(4, 9))
        m = int(rng.integers(1, 3))
        centres = rng.uniform(-20, 20, (m, 2))
        radii = rng.uniform(1.5, 4.0, m)
        pos = rng.uniform(-28, 28, (n, 2))
        dist = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(n) * 1e9
        clear = np.linalg.norm(pos[:, None] - centres[None], axis=2) - radii
        if dist.min() < 11.0 or clear.min() < 7.0:
            continue
        speed = rng.uniform(3.0, 5.0, n)
        kind = rng.integers(0, 3, n)
        partner = (np.arange(n) + rng.integers(1, n, n)) % n
        beyond = rng.uniform(-1, 1, (n, 2))
        beyond = 80.0 * beyond / np.linalg.norm(beyond, axis=1, keepdims=True)
        obstacle = rng.integers(0, m, n)

        def aim(p, kind=kind, partner=partner, beyond=beyond, obstacle=obstacle, centres=centres):
            return np.where((kind == 0)[:, None], p[partner], np.where((kind == 1)[:, None], centres[obstacle],
                                                                       beyond))

        to = aim(pos) - pos
        vel = speed[:, None] * to / np.linalg.norm(to, axis=1, keepdims=True)
        # room to brake: predicted braking plan keeps 3 m from the fence and 2 m from the others
        d, _ = predicted_closest_approach(FILTER_MODEL, DT, pos, vel)
        stop = pos + vel * 1.2
        if d < MIN_SEP + 2.0 or np.abs(stop).max() > half - 3.0:
            continue
        if (np.linalg.norm(stop[:, None] - centres[None], axis=2) - radii).min() < 2.0:
            continue
        return pos, vel, aim, speed, Obstacles(centres, radii, radii + 5.0), _square(half)


def test_random_encounters_never_breach() -> None:
    """200 seeded encounters: the true separation never drops below the minimum, no obstacle or fence entered."""
    sep, obs, fence, modified = [], [], [], 0
    for seed in range(200):
        rng = np.random.default_rng(1000 + seed)
        pos, vel, aim, speed, obstacles, geofence = _scenario(rng)
        out = fly(rng, pos, vel, aim, speed, obstacles=obstacles, fence=geofence, duration_s=4.0)
        sep.append(out["sep"])
        obs.append(out["obs"])
        fence.append(out["fence"])
        modified += out["modified"]
    assert min(sep) >= MIN_SEP, (min(sep), int(np.argmin(sep)))
    assert min(obs) >= 0.0, (min(obs), int(np.argmin(obs)))
    assert min(fence) >= 0.0, (min(fence), int(np.argmin(fence)))
    assert modified > 0


def test_static_other_bodies_are_avoided() -> None:
    """A held vehicle (other body) in the path of two formation vehicles."""
    rng = np.random.default_rng(7)
    others = np.array([[12.0, 0.2], [12.0, 10.0]])
    pos0 = np.array([[0.0, 0.0], [0.0, 10.0]])
    vel0 = np.array([[4.0, 0.0], [4.0, 0.0]])
    out = fly(rng, pos0, vel0, lambda p: p + np.array([10.0, 0.0]), np.array([4.0, 4.0]), others=others)
    assert out["others"] >= MIN_SEP
    assert out["sep"] >= MIN_SEP


def test_between_two_bodies_it_cannot_clear_it_never_commands_more_than_its_design_speed() -> None:
    """A hovering vehicle 4.2 m from two bodies on nearly opposite sides, each wanting 4.55 m: no command meets
    both barriers at once, so the filter says so (infeasible) at no more than its design speed; uncapped, the two
    nearly opposite constraints were met by a 9 m/s escape sideways (Monte Carlo seed 1 trial 232)."""
    filt = SafetyFilter(1, FILTER_MODEL, DT, min_separation_m=MIN_SEP, margin_m=1.5, design_speed_mps=4.0)
    bodies = MovingBodies(np.array([[4.2, 0.0], [-4.15, 0.35]]), np.zeros((2, 2)), np.full(2, 1.55), np.zeros(2))
    for _ in range(20):
        out = filt(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), bodies)
        assert np.linalg.norm(out.u_ne_mps, axis=1).max() <= 4.0 + 1e-6, out.u_ne_mps
    assert out.modified.all() and not out.feasible
    far = filt(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[5.0, 0.0]]), None)  # a wish above it stands
    assert np.allclose(far.u_ne_mps, [[5.0, 0.0]])
