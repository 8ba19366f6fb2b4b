"""Discrete ISA PID: P sign, exact integral rate, limits and anti-windup, derivative on the
measurement with its filter, bumpless tracking, NaN handling of clip."""

import math

import pytest

from autotuner.pid import clip, pid_step, pid_track
from autotuner.records import PID_STATE, new_record
from autotuner.settings import PidSettings

H = 0.1


def make(**kw):
    """(params, state) one-element records for PidSettings(**kw)."""
    return PidSettings(**kw).to_record(), new_record(PID_STATE)


def step(pp, ps, sp, pv, h=H):
    return pid_step(pp[0], ps[0], sp, pv, h)


# --- clip ---------------------------------------------------------------------------------


def test_clip_inside_and_outside():
    assert clip(0.3, -1.0, 2.0) == 0.3
    assert clip(-5.0, -1.0, 2.0) == -1.0
    assert clip(5.0, -1.0, 2.0) == 2.0
    assert clip(-1.0, -1.0, 2.0) == -1.0
    assert clip(2.0, -1.0, 2.0) == 2.0


def test_clip_nan_gives_the_lower_limit_and_infinities_clip():
    assert clip(math.nan, -1.0, 2.0) == -1.0
    assert clip(math.inf, -1.0, 2.0) == 2.0
    assert clip(-math.inf, -1.0, 2.0) == -1.0


# --- proportional ---------------------------------------------------------------------------


@pytest.mark.parametrize("kp", [2.5, -2.5])
def test_p_action_sign_follows_kp_and_error(kp):
    pp, ps = make(kp=kp, ti=0.0, td=0.0, out_min=-100.0, out_max=100.0)
    u_pos = step(pp, ps, 3.0, 1.0)  # e = +2
    assert u_pos == pytest.approx(2.0 * kp, rel=1e-15)
    pp, ps = make(kp=kp, ti=0.0, td=0.0, out_min=-100.0, out_max=100.0)
    u_neg = step(pp, ps, 1.0, 3.0)  # e = -2
    assert u_neg == pytest.approx(-2.0 * kp, rel=1e-15)
    assert math.copysign(1.0, u_pos) == math.copysign(1.0, kp)


# --- integral -------------------------------------------------------------------------------


def test_integral_accumulates_at_kp_h_over_ti_times_e():
    kp, ti, e = 1.5, 4.0, 0.8
    pp, ps = make(kp=kp, ti=ti, td=0.0, out_min=-100.0, out_max=100.0)
    rate = kp * H / ti * e
    for n in range(1, 51):
        u = step(pp, ps, e, 0.0)
        # output uses the integral of the previous scans, then the integral is advanced
        assert u == pytest.approx(kp * e + (n - 1) * rate, rel=1e-12)
        assert ps[0]["integral"] == pytest.approx(n * rate, rel=1e-12)
        assert ps[0]["limited"] == 0


def test_ti_zero_disables_the_integral():
    pp, ps = make(kp=2.0, ti=0.0, td=0.0, out_min=-100.0, out_max=100.0)
    for _ in range(20):
        u = step(pp, ps, 1.0, 0.0)
    assert u == 2.0
    assert ps[0]["integral"] == 0.0


# --- output limits and anti-windup ---------------------------------------------------------


def test_output_limits_and_limited_flag():
    pp, ps = make(kp=10.0, ti=0.0, td=0.0, out_min=-1.0, out_max=1.0)
    assert step(pp, ps, 5.0, 0.0) == 1.0
    assert ps[0]["limited"] == 1
    assert step(pp, ps, -5.0, 0.0) == -1.0
    assert ps[0]["limited"] == 1
    assert step(pp, ps, 0.05, 0.0) == pytest.approx(0.5)
    assert ps[0]["limited"] == 0


def test_back_calculation_integral_converges_at_the_limit():
    # At the limit the fixed point of I += kp h/ti e + h/tt (out_max - kp e - I) is
    # I* = out_max - kp e + tt kp e / ti, so the integral stops growing there.
    kp, ti, tt, e, out_max = 1.0, 1.0, 0.5, 10.0, 1.0
    pp, ps = make(kp=kp, ti=ti, td=0.0, tt=tt, out_min=-1.0, out_max=out_max)
    integrals = []
    for _ in range(300):
        assert step(pp, ps, e, 0.0) == out_max
        integrals.append(ps[0]["integral"])
    assert ps[0]["limited"] == 1
    assert abs(integrals[-1] - integrals[-2]) < 1e-12
    assert integrals[-1] == pytest.approx(out_max - kp * e + tt * kp * e / ti, rel=1e-9)


def _scans_to_leave_limit(tt):
    """Saturate with e = +10 for 200 scans, then reverse e to -0.5: scans until u < out_max."""
    pp, ps = make(kp=1.0, ti=1.0, td=0.0, tt=tt, out_min=-1.0, out_max=1.0)
    for _ in range(200):
        step(pp, ps, 10.0, 0.0)
    for n in range(1, 100_000):
        if step(pp, ps, -0.5, 0.0) < 1.0:
            return n, ps[0]["integral"]
    return math.inf, ps[0]["integral"]


def test_anti_windup_recovers_quickly_compared_with_none():
    n_aw, _ = _scans_to_leave_limit(tt=0.0)  # default tracking time (Ti)
    n_none, _ = _scans_to_leave_limit(tt=1e12)  # tracking practically off: windup
    assert n_aw <= 2
    assert n_none > 100 * n_aw


def test_windup_without_back_calculation_grows_linearly():
    # the comparison case really winds up: integral ~ 200 scans * kp h/ti * e
    pp, ps = make(kp=1.0, ti=1.0, td=0.0, tt=1e12, out_min=-1.0, out_max=1.0)
    for _ in range(200):
        step(pp, ps, 10.0, 0.0)
    assert ps[0]["integral"] == pytest.approx(200 * H * 10.0, rel=1e-6)


# --- derivative on the measurement -----------------------------------------------------------


def test_setpoint_step_gives_no_derivative_kick():
    kp = 2.0
    pp, ps = make(kp=kp, ti=0.0, td=5.0, deriv_filter=10.0, out_min=-100.0, out_max=100.0)
    pv = 1.0
    for _ in range(5):
        assert step(pp, ps, 1.0, pv) == 0.0
    u = step(pp, ps, 4.0, pv)  # setpoint step of +3
    assert u == pytest.approx(kp * 3.0, rel=1e-15)
    assert ps[0]["dterm"] == 0.0


def test_pv_ramp_gives_the_filtered_derivative():
    kp, td, n_filt, slope = 2.0, 3.0, 10.0, 0.05
    pp, ps = make(kp=kp, ti=0.0, td=td, deriv_filter=n_filt, out_min=-100.0, out_max=100.0)
    tf = td / n_filt
    alpha = tf / (tf + H)
    beta = kp * td / (tf + H)
    d_ref = 0.0
    for k in range(200):
        pv = slope * k * H
        u = step(pp, ps, 0.0, pv)
        if k > 0:  # the first scan initialises pv_prev: no change seen
            d_ref = alpha * d_ref - beta * slope * H
        assert ps[0]["dterm"] == pytest.approx(d_ref, rel=1e-12, abs=1e-15)
        assert u == pytest.approx(-kp * pv + d_ref, rel=1e-12)
    # converges to -Kp Td dpv/dt
    assert ps[0]["dterm"] == pytest.approx(-kp * td * slope, rel=1e-9)


# --- tracking (bumpless transfer) --------------------------------------------------------------


def test_track_then_step_continues_from_the_tracked_output():
    pp, ps = make(kp=1.7, ti=6.0, td=2.0, deriv_filter=10.0, out_min=-100.0, out_max=100.0)
    step(pp, ps, 1.0, 0.2)  # an initialised controller
    for _ in range(100):  # pv steps 0.2 -> 0.4 and stays: the derivative decays away
        pid_track(pp[0], ps[0], 1.0, 0.4, H, 7.25)
    assert ps[0]["limited"] == 0
    u = step(pp, ps, 1.0, 0.4)
    assert u == pytest.approx(7.25, abs=1e-9)


def test_track_on_a_pv_ramp_then_step_moves_by_about_one_scan_of_p_action():
    kp, slope = 1.7, 0.02
    pp, ps = make(kp=kp, ti=6.0, td=2.0, deriv_filter=10.0, out_min=-100.0, out_max=100.0)
    step(pp, ps, 1.0, 0.0)
    for k in range(1, 101):
        pid_track(pp[0], ps[0], 1.0, slope * k * H, H, 3.0)
    u = step(pp, ps, 1.0, slope * 101 * H)
    # one scan of P on the ramp plus the integral of one scan; the derivative has settled
    assert abs(u - 3.0) <= 2.0 * kp * slope * H + kp * H / 6.0 * 1.0 + 1e-9


def test_track_on_a_fresh_state_then_step_is_bumpless():
    # The first scan of a block in manual tracks an uninitialised PID state; switching to
    # automatic on the next scan, with pv and sp unchanged, must give the tracked output.
    pp, ps = make(kp=0.5, ti=10.0, td=2.0, deriv_filter=10.0, out_min=-10.0, out_max=10.0)
    pid_track(pp[0], ps[0], 2.0, 2.0, 0.01, 1.0)
    u = pid_step(pp[0], ps[0], 2.0, 2.0, 0.01)
    assert u == pytest.approx(1.0, abs=1e-9)
    # pv never changed, so no derivative may have been seen
    assert ps[0]["dterm"] == 0.0
