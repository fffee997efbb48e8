"""The "px4" response against real PX4 SITL (SIH quadcopter, tests/data/px4_sitl): the commanded traces of
steps.csv (stock gains) and steps_p4.csv (MPC_XY_VEL_P_ACC = 4) replayed through the pure kinematics step.

Like is compared with like: PX4's measured velocity is its EKF estimate, which its controller tracks, so the
model's velocity is replayed noise-free (no estimate errors) and compared with PX4's *reported* velocity, as
fit.json's model_validation does; the estimate errors are checked separately against EKF minus SIH truth.
Per segment the RMS is checked on the commanded axes, the vertical, and the horizontal axes pooled (per-axis RMS
over north and east): the uncommanded horizontal axis carries the EKF's own cross-axis wander (up to 0.16 m/s RMS
in the 5 -> -5 m/s reversal, visible in PX4's reported velocity), which no noise-free model can predict.

    python tests/sim_stub/test_px4_response.py      # prints every figure these tests check
"""

from __future__ import annotations

import json
import math
from functools import cache

import numpy as np
import pytest

from sim_stub import kinematics as k
from sim_stub.px4 import PARAMS
from tests.sitl_data import DATA, load

DT_S = 0.01  # the emulator's physics step (100 Hz)
FIT = json.loads((DATA / "fit.json").read_text())
RUNS = {"steps.csv": ("default_gains", 1.8, 183.75), "steps_p4.csv": ("MPC_XY_VEL_P_ACC_4", 4.0, 56.95)}
RMS_MAX_MPS = 0.15
REL_TOL = 0.15



def limits(n: int, response: str = "px4", **params: float) -> k.Limits:
    values = {name: spec.default for name, spec in PARAMS.items()} | params
    return k.limits_from_params([values] * n, [response] * n)


def hovering(vel_ned_mps: np.ndarray, altitude_m: float = 10.0) -> k.KinematicState:
    """Vehicles (one per row of vel_ned_mps) in the air, in the steady state of the px4 loop at that velocity."""
    v = np.array(vel_ned_mps, dtype=float).reshape(-1, 3)
    state = k.KinematicState.at_rest(np.tile([0.0, 0.0, -altitude_m], (len(v), 1)), on_ground=False)
    accel = k.DRAG_PER_S * v  # the thrust balances the drag
    norm = np.maximum(np.hypot(accel[:, 0], accel[:, 1]), 1e-9)
    tilt = accel[:, :2] * (np.arctan2(norm, k.GRAVITY_MPS2) / norm)[:, None]  # level flight at that acceleration
    thrust = (k.GRAVITY_MPS2 - accel[:, 2]) / np.cos(np.hypot(tilt[:, 0], tilt[:, 1]))
    return state._replace(vel_ned_mps=v, vel_int_mps2=accel.copy(), tilt_rad=tilt, thrust_mps2=thrust)


def fly(state: k.KinematicState, cmd_ned_mps: np.ndarray, lim: k.Limits, estimate: k.EstimateModel | None = None,
        white: np.ndarray | None = None, shaped: bool = False, dt_s: float = DT_S
        ) -> tuple[k.KinematicState, np.ndarray, np.ndarray]:
    """Step N vehicles through cmd_ned_mps (T, N, 3) or (T, 3), one row per dt_s: the final state, velocities
    (T, N, 3) or (T, 3), and down positions (T, N) or (T,)."""
    single = cmd_ned_mps.ndim == 2
    cmds = cmd_ned_mps[:, None] if single else cmd_ned_mps
    n = cmds.shape[1]
    vel = np.empty_like(cmds)
    down = np.empty(cmds.shape[:2])
    cmd = k.Command(cmds[0], np.full(n, np.nan), np.ones(n, dtype=bool), np.zeros(n), np.full(n, shaped))
    for i, c in enumerate(cmds):
        if estimate is not None:
            state = k.advance_estimate(state, estimate, dt_s, white[i])
        state = k.step(state, cmd._replace(vel_ned_mps=c), lim, dt_s)
        vel[i] = state.vel_ned_mps
        down[i] = state.pos_ned_m[:, 2]
    return (state, vel[:, 0], down[:, 0]) if single else (state, vel, down)


def offboard_trace(name: str, t_end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PX4's offboard samples up to t_end: times, setpoints in effect, measured (EKF) velocities."""
    d = load(name)
    ok = (d["mode"] == "OFFBOARD") & ~np.isnan(d["cmd_vn"]) & (d["t_s"] <= t_end)
    cmd = np.stack([d["cmd_vn"][ok], d["cmd_ve"][ok], d["cmd_vd"][ok]], axis=1)
    return d["t_s"][ok], cmd, np.stack([d["vn"][ok], d["ve"][ok], d["vd"][ok]], axis=1)


@cache
def replay_all() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Both runs replayed at once (one vehicle each, with that run's MPC_XY_VEL_P_ACC): per run the time grid
    and the model's velocity on it (row i: after the step that starts at the run's start + i * DT_S)."""
    grids, held, first = [], [], []
    for name, (_, _, t_end) in RUNS.items():
        t, cmd, measured = offboard_trace(name, t_end + 1)
        grid = np.arange(t[0], t_end, DT_S)
        # The setpoint in effect at a sample changed somewhere since the previous one: switch half-way.
        held.append(cmd[np.searchsorted((t[1:] + t[:-1]) / 2, grid)])
        grids.append(grid + DT_S)
        first.append(measured[0])
    steps = max(len(h) for h in held)
    cmds = np.stack([np.concatenate([h, np.repeat(h[-1:], steps - len(h), axis=0)]) for h in held], axis=1)
    values = {name: spec.default for name, spec in PARAMS.items()}
    lim = k.limits_from_params([values | {"MPC_XY_VEL_P_ACC": kp} for _, kp, _ in RUNS.values()], ["px4"] * 2)
    _, vel, _ = fly(hovering(np.array(first)), cmds, lim)
    return {name: (grid, vel[: len(grid), i]) for i, (name, grid) in enumerate(zip(RUNS, grids))}


def replay_fine(name: str) -> tuple[np.ndarray, np.ndarray]:
    return replay_all()[name]


@cache
def replay(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """At PX4's sample times: time, commanded, PX4's measured (EKF) and the model's velocity."""
    t, cmd, measured = offboard_trace(name, RUNS[name][2])
    grid, vel = replay_fine(name)
    model = np.stack([np.interp(t, grid, vel[:, i]) for i in range(3)], axis=1)
    return t, cmd, measured, model


AXES = {"n": 0, "e": 1, "d": 2}


def segments(name: str) -> list[tuple[str, float, float, tuple[int, ...]]]:
    """(label, start, end, commanded axes): every step of fit.json, every sine and the rest after it."""
    key = RUNS[name][0]
    out: dict[tuple[str, float], tuple[str, float, float, set[int]]] = {}
    for s in FIT[key]["steps"]:
        seg = out.setdefault((s["segment"], s["t_cmd_s"]), (s["segment"], s["t_cmd_s"], s["t_cmd_s"] + s["hold_s"],
                                                             set()))
        seg[3].add(AXES[s["axis"]])
    d = load(name)
    labels = d["phase"]
    for label in dict.fromkeys(labels):
        if label.startswith("SIN"):
            t = d["t_s"][labels == label]
            out[(label, t[0])] = (label, float(t[0]), float(t[-1]), {0})
    return [(label, t0, t1, tuple(sorted(ax))) for label, t0, t1, ax in out.values()]


def segment_rms(name: str) -> list[tuple[str, float, float, float]]:
    """Per segment: RMS velocity error (model - PX4) horizontal (per axis, n and e pooled), vertical, commanded."""
    t, _, measured, model = replay(name)
    out = []
    for label, t0, t1, axes in segments(name):
        m = (t >= t0) & (t < t1)
        err = model[m] - measured[m]
        horizontal = math.sqrt(float(np.mean(err[:, :2] ** 2)))
        vertical = math.sqrt(float(np.mean(err[:, 2] ** 2)))
        commanded = math.sqrt(float(np.mean(err[:, list(axes)] ** 2)))
        out.append((label, horizontal, vertical, commanded))
    return out


def step_figures(t: np.ndarray, v: np.ndarray, t_cmd: float, hold_s: float, to: float) -> dict[str, float | None]:
    """fit.json's definitions: times from the command (crossings interpolated), normalised by the velocity present
    at the command."""
    m = (t >= t_cmd) & (t < t_cmd + hold_s)
    tt, vv = t[m] - t_cmd, v[m]
    v0 = float(np.interp(t_cmd, t, v))
    frac = (vv - v0) / (to - v0)

    def reach(level: float) -> float | None:
        hit = np.nonzero(frac >= level)[0]
        if not len(hit):
            return None
        i = hit[0]
        if i == 0:
            return float(tt[0])
        return float(tt[i - 1] + (level - frac[i - 1]) / (frac[i] - frac[i - 1]) * (tt[i] - tt[i - 1]))

    return {"t10_s": reach(0.1), "t50_s": reach(0.5), "t90_s": reach(0.9),
            "overshoot_pct": max(0.0, float(frac.max()) - 1.0) * 100, "fraction_reached_at_end": float(frac[-1])}


def model_steps(name: str) -> list[tuple[dict, dict[str, float | None]]]:
    grid, vel = replay_fine(name)
    return [(s, step_figures(grid, vel[:, AXES[s["axis"]]], s["t_cmd_s"], s["hold_s"], s["to"]))
            for s in FIT[RUNS[name][0]]["steps"]]


def sine_gain_phase(t: np.ndarray, cmd: np.ndarray, v: np.ndarray, freq_hz: float) -> tuple[float, float]:
    """Least-squares sinusoids at freq_hz: gain and phase (deg) of v relative to cmd."""
    basis = np.stack([np.sin(2 * np.pi * freq_hz * t), np.cos(2 * np.pi * freq_hz * t), np.ones_like(t)], axis=1)
    (cs, cc, _), (vs, vc, _) = (np.linalg.lstsq(basis, y, rcond=None)[0] for y in (cmd, v))
    gain = math.hypot(vs, vc) / math.hypot(cs, cc)
    phase = math.degrees(math.atan2(vc, vs) - math.atan2(cc, cs))
    return gain, (phase + 180) % 360 - 180


def sines() -> list[tuple[dict, tuple[float, float], tuple[float, float]]]:
    """Per sine of fit.json: the figures, PX4's measured and the model's (gain, phase) over the last 3 of 4 periods."""
    t, cmd, measured, model = replay("steps.csv")
    d = load("steps.csv")
    out = []
    for s in FIT["default_gains"]["sines"]:
        start = d["t_s"][d["phase"] == s["segment"]][0]
        f = s["freq_px4_time_hz"]
        m = (t >= start + 1 / f) & (t < start + 4 / f)
        out.append((s, sine_gain_phase(t[m], cmd[m, 0], measured[m, 0], f),
                    sine_gain_phase(t[m], cmd[m, 0], model[m, 0], f)))
    return out


# ---- velocity response -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(RUNS))
def test_replayed_trace_matches_px4_within_rms_per_segment(name):
    worst = []
    for label, horizontal, vertical, commanded in segment_rms(name):
        if max(horizontal, vertical, commanded) > RMS_MAX_MPS:
            worst.append(f"{label}: h {horizontal:.3f} v {vertical:.3f} commanded {commanded:.3f}")
    assert not worst, f"{name}: segments off PX4 by more than {RMS_MAX_MPS} m/s RMS: {worst}"
    t, _, measured, model = replay(name)
    window = t >= 4.0  # fit.json's window: from the first step on
    whole = math.sqrt(float(np.mean((model[window] - measured[window]) ** 2)))
    assert whole < 0.08  # fit.json's model_validation: 0.070 (stock) / 0.091 (P = 4) m/s


def fast_phase(px4: dict) -> bool:
    """PX4 passed 90 % in the fast phase of the response and stayed there (elsewhere t90 lies in the slow creep,
    where the EKF's +-0.15 m/s error on a 1-2 m/s step decides when 90 % is crossed: noise, not dynamics)."""
    return px4["t90_s"] is not None and px4["t90_s"] < 1.5 and px4["fraction_reached_at_end"] >= 0.93


# (t50, fast-phase t90) relative tolerances and overshoot tolerance (percentage points). Horizontal t50: the 15 %
# asked for. Where the model is known to be off PX4 (sim_stub/README.md, "Where it differs from PX4") the tolerance
# is what it achieves, so that drifting further still fails: PX4's vertical steps are faster (t50 0.17-0.21 s, up
# to 11 % overshoot; the model 0.23-0.27 s, no overshoot), and PX4's returns to zero at P = 4 overshoot a few per
# cent, which the model does not, so it crosses 90 % later.
TOLERANCES = {"horizontal": (REL_TOL, 0.35, 5.0), "vertical": (0.5, 1.1, 12.0)}


@pytest.mark.parametrize("name", list(RUNS))
def test_step_rise_times_overshoot_and_creep_match_px4(name):
    bad = []
    creep_px4, creep_model = [], []
    for px4, model in model_steps(name):
        label = f"{px4['segment']}/{px4['axis']}"
        t50_tol, t90_tol, overshoot_tol = TOLERANCES["vertical" if px4["axis"] == "d" else "horizontal"]
        if model["t50_s"] is None or abs(model["t50_s"] - px4["t50_s"]) > t50_tol * px4["t50_s"]:
            bad.append(f"{label} t50: PX4 {px4['t50_s']:.3f} s, model {model['t50_s']}")
        if fast_phase(px4):
            if model["t90_s"] is None or abs(model["t90_s"] - px4["t90_s"]) > t90_tol * px4["t90_s"]:
                bad.append(f"{label} t90: PX4 {px4['t90_s']:.3f} s, model {model['t90_s']}")
        elif px4["axis"] != "d":  # the slow tail: how far the step got in its 8 s
            creep_px4.append(px4["fraction_reached_at_end"])
            creep_model.append(model["fraction_reached_at_end"])
            if abs(model["fraction_reached_at_end"] - px4["fraction_reached_at_end"]) > 0.10:
                bad.append(f"{label} reached at end: PX4 {px4['fraction_reached_at_end']:.2f}, "
                           f"model {model['fraction_reached_at_end']:.2f}")
        if abs(model["overshoot_pct"] - px4["overshoot_pct"]) > max(REL_TOL * px4["overshoot_pct"], overshoot_tol):
            bad.append(f"{label} overshoot: PX4 {px4['overshoot_pct']:.1f} %, model {model['overshoot_pct']:.1f} %")
    assert not bad, bad
    # PX4's horizontal steps are still ~10 % short after 8 s (the integrator's creep); so is the model
    assert np.mean(creep_model) == pytest.approx(np.mean(creep_px4), abs=0.05)
    assert np.mean(creep_model) < 0.95


def test_sine_gain_and_phase_match_px4_up_to_half_a_hertz():
    for px4, measured, model in sines():
        if px4["freq_hz"] > 0.5:
            continue
        # the same fit on PX4's trace reproduces fit.json's figures
        assert measured[0] == pytest.approx(px4["gain"], rel=0.03)
        assert measured[1] == pytest.approx(px4["phase_deg"], abs=5.0)
        assert model[0] == pytest.approx(measured[0], rel=REL_TOL), px4["segment"]
        assert model[1] == pytest.approx(measured[1], rel=REL_TOL), px4["segment"]


def north_step(kp: float, response: str = "px4") -> dict[str, float | None]:
    """Figures of a 0 -> 1 m/s north step held 8 s (PX4's N+1)."""
    cmd = np.zeros((int(8 / DT_S), 3))
    cmd[:, 0] = 1.0
    _, vel, _ = fly(hovering(np.zeros(3)), cmd, limits(1, response, MPC_XY_VEL_P_ACC=kp))
    t = DT_S * np.arange(len(cmd) + 1)
    return step_figures(t, np.concatenate([[0.0], vel[:, 0]]), 0.0, 8.0, 1.0)


def north_step_t50(kp: float) -> float:
    return north_step(kp)["t50_s"]


def test_setting_mpc_xy_vel_p_acc_reproduces_the_p4_run():
    stock, p4 = FIT["default_gains"]["steps"][0], FIT["MPC_XY_VEL_P_ACC_4"]["steps"][0]
    assert stock["segment"] == p4["segment"] == "N+1"
    assert north_step_t50(1.8) == pytest.approx(stock["t50_s"], rel=REL_TOL)  # PX4: 0.67 s
    assert north_step_t50(4.0) == pytest.approx(p4["t50_s"], rel=REL_TOL)  # PX4: 0.40 s
    assert north_step_t50(1.8) > (1 + REL_TOL) * p4["t50_s"]  # the gain is what makes the difference


def test_the_fast_response_is_not_px4():
    """These figures tell the responses apart: the emulator's original lag fails them."""
    px4 = FIT["default_gains"]["steps"][0]
    fast = north_step(1.8, "fast")
    assert fast["t50_s"] < (1 - REL_TOL) * px4["t50_s"]  # 0.3 s vs PX4's 0.67 s
    assert fast["fraction_reached_at_end"] > 0.99 > px4["fraction_reached_at_end"] + 0.05  # no creep: all there


def test_acceleration_limits_do_not_act_offboard_but_shape_auto_mode_setpoints():
    cmd = np.zeros((int(1.5 / DT_S), 3))
    cmd[:, 0] = 5.0
    _, offboard, _ = fly(hovering(np.zeros(3)), cmd, limits(1))
    _, auto, _ = fly(hovering(np.zeros(3)), cmd, limits(1), shaped=True)
    acc_offboard = np.max(np.diff(offboard[:, 0])) / DT_S
    acc_auto = np.max(np.diff(auto[:, 0])) / DT_S
    # PX4's N+5 step peaked at 5.4 m/s^2 with MPC_ACC_HOR = 3 (the model: ~4.4, see the README's differences)
    assert acc_offboard > 4.0
    assert acc_offboard == pytest.approx(FIT["default_gains"]["steps"][4]["max_acc_mps2"], rel=0.25)
    assert acc_auto < 3.2  # MPC_ACC_HOR 3 on the setpoint: the vehicle follows the ramp
    # the tilt limit (MPC_TILTMAX_AIR 45 deg) bounds a 5 -> -5 m/s reversal: PX4 saw 8.9 / 9.1 m/s^2 and
    # 40 / 44 deg (stock / P = 4)
    for key, kp in (("default_gains", 1.8), ("MPC_XY_VEL_P_ACC_4", 4.0)):
        px4 = FIT[key]["steps"][5]
        assert px4["segment"] == "N-5"
        state, tilt, vel = hovering(np.array([4.5, 0.0, 0.0])), [], []
        for _ in range(150):
            state = k.step(state, k.Command(np.array([[-5.0, 0.0, 0.0]]), np.full(1, np.nan), np.ones(1, dtype=bool),
                                            np.zeros(1)), limits(1, MPC_XY_VEL_P_ACC=kp), DT_S)
            tilt.append(math.degrees(float(np.linalg.norm(state.tilt_rad))))
            vel.append(float(state.vel_ned_mps[0, 0]))
        assert -np.min(np.diff(vel)) / DT_S == pytest.approx(px4["max_acc_mps2"], rel=REL_TOL)
        assert max(tilt) <= 45.0 + 1e-6
        assert max(tilt[30:]) == pytest.approx(px4["max_tilt_deg"], rel=0.2)  # stock: 35 (PX4 40), P = 4: 44 (44)


# ---- estimate errors ---------------------------------------------------------------------------------------------

def measured_errors(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """EKF minus SIH truth in offboard flight: per-axis RMS about the mean, 1/e times, means; true climb rate."""
    d = load(name)
    t_end = RUNS[name][2]
    ok = (d["mode"] == "OFFBOARD") & (d["t_s"] > 1.1) & (d["t_s"] < t_end)
    t = d["t_s"][ok]
    grid = np.arange(t[0], t[-1], 0.05)
    err = np.stack([np.interp(grid, t, (d[a] - d["true_" + a])[ok]) for a in ("vn", "ve", "vd")], axis=1)
    climb = (d["true_alt_amsl"][ok][-1] - d["true_alt_amsl"][ok][0]) / (t[-1] - t[0])
    return err.std(axis=0), correlation_times(err, 0.05), err.mean(axis=0), float(climb)


def correlation_times(x: np.ndarray, dt_s: float) -> np.ndarray:
    """1/e autocorrelation time of each column of x (T, 3), or averaged over vehicles for x (T, N, 3)."""
    x = x[:, None] if x.ndim == 2 else x
    y = x - x.mean(axis=0)
    spectrum = np.fft.rfft(y, 2 * len(y), axis=0)
    acf = np.fft.irfft(spectrum * np.conj(spectrum), axis=0)[: len(y)].mean(axis=1)
    return np.argmax(acf / acf[0] < math.exp(-1), axis=0) * dt_s


VEHICLES, SECONDS, DT_EST_S = 24, 300.0, 0.05


@cache
def simulated_errors() -> tuple[np.ndarray, np.ndarray]:
    """The estimate-error process of VEHICLES flying vehicles for SECONDS: velocity and position errors (T, N, 3)."""
    state = k.KinematicState.at_rest(np.zeros((VEHICLES, 3)), on_ground=False)
    model = k.estimate_model([True] * VEHICLES)
    white = np.random.default_rng(7).standard_normal((int(SECONDS / DT_EST_S), VEHICLES, 3))
    vel, pos = np.empty_like(white), np.empty_like(white)
    for i, w in enumerate(white):
        state = k.advance_estimate(state, model, DT_EST_S, w)
        vel[i], pos[i] = state.vel_err_mps, state.pos_err_m
    skip = int(60 / DT_EST_S)  # settled
    return vel[skip:], pos[skip:]


def test_estimate_error_process_has_the_measured_rms_and_time_constant():
    vel, pos = simulated_errors()
    rms = (vel - vel.mean(axis=0)).std(axis=(0, 1))
    tau, mean = correlation_times(vel, DT_EST_S), vel.mean(axis=(0, 1))
    runs = [measured_errors(name) for name in RUNS]
    px4_rms = np.mean([r[0] for r in runs], axis=0)
    px4_tau = np.mean([r[1] for r in runs], axis=0)
    px4_mean = np.mean([r[2] for r in runs], axis=0)
    assert rms == pytest.approx(px4_rms, rel=0.15)  # PX4: ~0.14 / 0.29 / 0.15 m/s
    assert tau == pytest.approx(px4_tau, rel=0.25)  # PX4: ~3.4 / 2.4 / 4.2 s
    assert mean[2] == pytest.approx(px4_mean[2], abs=0.01)  # the EKF vd bias, ~ +0.064 m/s
    assert abs(mean[0]) < 0.02 and abs(mean[1]) < 0.02
    px4_pos = np.mean([measured_position_errors(name)[1].std(axis=0) for name in RUNS], axis=0)
    assert pos.std(axis=(0, 1)) == pytest.approx(px4_pos, rel=0.25)  # PX4: 0.15 / 0.20 / 0.27 m


@cache
def climb_for_3_minutes(n: int = 6, dt_s: float = 0.025) -> tuple[k.KinematicState, np.ndarray, np.ndarray]:
    """n vehicles told vd = 0 (on their estimate) for 180 s: final state, true velocities, true climbs (m)."""
    cmd = np.zeros((int(180.0 / dt_s), n, 3))
    white = np.random.default_rng(3).standard_normal(cmd.shape)
    state = hovering(np.zeros((n, 3)), altitude_m=20.0)
    state, vel, down = fly(state, cmd, limits(n), k.estimate_model([True] * n), white, dt_s=dt_s)
    return state, vel, -20.0 - down[-1]


def test_holding_zero_vd_on_the_estimate_really_climbs_while_the_reported_altitude_follows_the_truth():
    climbs_px4 = [measured_errors(name)[3] * 180 for name in RUNS]
    assert all(10.0 < c < 13.0 for c in climbs_px4)  # PX4: 12.3 and 11.0 m per 3 minutes
    state, vel, climbs = climb_for_3_minutes()
    assert np.all((climbs > 5.0) & (climbs < 16.0)), climbs  # PX4: 5-13 m in 3 minutes
    assert 9.0 < float(np.mean(climbs)) < 13.5, climbs
    # while the vehicle holds vd = 0 on its estimate, the reported altitude (truth + position error) stays within
    # about a metre of the truth
    assert np.all(np.abs(state.pos_err_m[:, 2]) < 1.2)
    assert np.abs(np.mean(vel[len(vel) // 2:, :, 2] + state.vel_err_mps[:, 2])) < 0.05


def measured_position_errors(name: str, dt_s: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """PX4's velocity error and position error (reported minus true, demeaned), (T, 3) each, in offboard flight.
    North/east: the data has no true horizontal position, so EKF position minus the integrated SIH truth velocity
    (detrended: the integral of the 2-decimal truth drifts by ~mm/s); down: reported minus true altitude."""
    d = load(name)
    ok = (d["mode"] == "OFFBOARD") & (d["t_s"] > 1.1) & (d["t_s"] < RUNS[name][2])
    t = d["t_s"][ok]
    grid = np.arange(t[0], t[-1], dt_s)
    trend = np.stack([np.ones_like(grid), grid - grid[0]], axis=1)
    vel_err = np.stack([np.interp(grid, t, (d[a] - d["true_" + a])[ok]) for a in ("vn", "ve", "vd")], axis=1)
    pos_err = np.empty_like(vel_err)
    for i, axis in enumerate("ne"):
        err = np.interp(grid, t, d[axis][ok]) - np.cumsum(np.interp(grid, t, d["true_v" + axis][ok])) * dt_s
        pos_err[:, i] = err - trend @ np.linalg.lstsq(trend, err, rcond=None)[0]
    pos_err[:, 2] = -np.interp(grid, t, (-d["d"] - d["true_alt_amsl"])[ok])  # the local origin is unknown
    return vel_err, pos_err - pos_err.mean(axis=0)


def test_the_position_error_model_explains_px4s_position_error():
    """PX4's position error is its velocity error pulled back to GPS/baro at POS_ERR_GAIN_PER_S (per axis): the
    emulator's position-error update, fed PX4's own velocity error, reproduces it."""
    dt_s = 0.05
    for name in RUNS:
        vel_err, pos_err = measured_position_errors(name, dt_s)
        gain = np.array(k.POS_ERR_GAIN_PER_S)
        pull = np.exp(-gain * dt_s)
        model = np.empty_like(vel_err)
        state = np.zeros(3)
        for i, e in enumerate(vel_err):  # as advance_estimate
            state = state * pull + e * (1 - pull) / gain
            model[i] = state
        model[:, :2] -= np.mean(model[:, :2], axis=0)  # compared as the measurement: demeaned
        for axis in range(3):
            m = model[:, axis] - model[:, axis].mean()
            assert np.corrcoef(m, pos_err[:, axis])[0, 1] > 0.75, (name, axis)  # 0.79-0.98
            assert m.std() == pytest.approx(pos_err[:, axis].std(), rel=0.25), (name, axis)  # 0.15 / 0.20 / 0.27 m


def test_reported_altitude_stays_within_a_metre_of_the_truth_in_a_long_flight():
    _, pos = simulated_errors()
    assert np.percentile(np.abs(pos[..., 2]), 99) < 1.0
    assert np.max(np.abs(pos[..., 2])) < 1.5


# ---- figures ----------------------------------------------------------------------------------------------------

def main() -> None:
    for name in RUNS:
        t, _, measured, model = replay(name)
        window = t >= 4.0
        err = model[window] - measured[window]
        print(f"{name}: whole-run RMS {math.sqrt(float(np.mean(err ** 2))):.4f} m/s, per axis n/e/d "
              f"{np.round(np.sqrt(np.mean(err ** 2, axis=0)), 4).tolist()}")
        print("  segment      RMS h     v     cmd")
        for label, horizontal, vertical, commanded in segment_rms(name):
            print(f"  {label:10s} {horizontal:6.3f} {vertical:6.3f} {commanded:6.3f}")
        print("  step          t50 PX4/model    t90 PX4/model   overshoot PX4/model   reached at end PX4/model")
        for px4, mod in model_steps(name):
            def fmt(v: float | None) -> str:
                return "  -  " if v is None else f"{v:5.2f}"
            print(f"  {px4['segment'] + '/' + px4['axis']:12s} {fmt(px4['t50_s'])} {fmt(mod['t50_s'])}"
                  f"      {fmt(px4['t90_s'])} {fmt(mod['t90_s'])}      {px4['overshoot_pct']:5.1f} "
                  f"{mod['overshoot_pct']:5.1f}      {px4['fraction_reached_at_end']:5.2f} "
                  f"{mod['fraction_reached_at_end']:5.2f}")
    print("sines: freq  gain PX4/model  phase PX4/model (deg)")
    for px4, measured, model in sines():
        print(f"  {px4['freq_hz']:5.2f}  {measured[0]:.3f} {model[0]:.3f}   {measured[1]:7.1f} {model[1]:7.1f}")
    vel, pos = simulated_errors()
    for name in RUNS:
        rms, tau, mean, climb = measured_errors(name)
        pos_rms = measured_position_errors(name)[1].std(axis=0)
        print(f"estimate errors PX4 {name}: RMS {np.round(rms, 3).tolist()} 1/e {np.round(tau, 2).tolist()} s "
              f"mean {np.round(mean, 3).tolist()} position error RMS {np.round(pos_rms, 3).tolist()} "
              f"true climb {climb * 180:.1f} m / 3 min")
    print(f"estimate errors model ({VEHICLES} vehicles x {SECONDS:.0f} s): "
          f"RMS {np.round((vel - vel.mean(axis=0)).std(axis=(0, 1)), 3).tolist()} "
          f"1/e {np.round(correlation_times(vel, DT_EST_S), 2).tolist()} s "
          f"mean {np.round(vel.mean(axis=(0, 1)), 3).tolist()} "
          f"position error RMS {np.round(pos.std(axis=(0, 1)), 3).tolist()} max |down| {np.abs(pos[..., 2]).max():.2f} m")
    state, _, climbs = climb_for_3_minutes()
    print(f"vd = 0 for 3 minutes, model: true climbs {np.round(climbs, 1).tolist()} m, final |reported - true "
          f"altitude| {np.round(np.abs(state.pos_err_m[:, 2]), 2).tolist()} m")


if __name__ == "__main__":
    main()
