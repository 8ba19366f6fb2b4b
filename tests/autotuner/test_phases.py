"""The tuning phases, one transition at a time, from hand-built state records.

Each phase function is called once per scan the way the block calls it: ``phase_scans`` and
``tune_scans`` are incremented first, then ``phase_xxx(st, tp, pv, t, h)`` with the record
views ``state[0]`` and ``params[0]``.
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from autotuner.detectors import (
    CY_N,
    CY_STARTED,
    CY_T_UP,
    LC_DELAY,
    LC_Y_PREV,
    SS_COUNT,
    cycle_reset,
)
from autotuner.enums import ErrorId, ModelForm, Phase
from autotuner.identify import (
    THETA_CRITICAL_CAP,
    THETA_LIMIT_CYCLE,
    THETA_PRETEST,
    critically_damped,
    solve_ab,
)
from autotuner.phases import (
    phase_compute,
    phase_dead_time,
    phase_freeze,
    phase_gain_pretest,
    phase_refine,
    phase_relay1,
    phase_relay2,
    phase_sat_relay1,
    phase_sat_relay2,
    phase_tune,
    run_phase,
)
from autotuner.records import TUNER_STATE, new_record
from autotuner.refine import LOOP_RELAY, LOOP_SATURATION, LOOP_SATURATION_INTEGRAL, model_cycle
from autotuner.relay import saturation_relay
from autotuner.settings import TunerSettings
from autotuner.tuning import RULE_SIMC, RULE_ZN, tune
from plant_sim.kernel import plant_advance, plant_output
from plant_sim.model import PlantSpec, discretize

H = 0.01
B = 0.1


def params(**kw):
    kw.setdefault("sample_time", H)
    kw.setdefault("relay_amplitude", B)
    return TunerSettings(**kw).to_record()


def state(**fields):
    st = new_record(TUNER_STATE)
    cycle_reset(st[0]["cycle"])
    for k, v in fields.items():
        st[0][k] = v
    return st


def scan(fn, st, tp, pv):
    """One scan of phase function fn, counted as the block counts it; returns the next phase."""
    st["phase_scans"] += 1
    st["tune_scans"] += 1
    t = float(st[0]["tune_scans"]) * H
    return int(fn(st[0], tp[0], pv, t, H))


def drive(fn, stay, st, tp, pv_of_j, max_scans, each=None):
    """Scan fn while it returns ``stay``; pv_of_j(j) gives pv at phase scan j (1-based).

    Returns (next phase, j of the scan that left). ``each(j, st, pv)`` runs after every scan."""
    for _ in range(max_scans):
        j = int(st[0]["phase_scans"]) + 1
        pv = pv_of_j(j)
        nxt = scan(fn, st, tp, pv)
        if each is not None:
            each(j, st, pv)
        if nxt != stay:
            return nxt, j
    return stay, max_scans


# --- plant 1 of the paper, exact frequencies -------------------------------------------------

P1_K, P1_THETA, P1_T1, P1_T2 = 2.0, 3.0, 10.0, 2.0


def _p1_phase(w):
    return -P1_THETA * w - math.atan(P1_T1 * w) - math.atan(P1_T2 * w)


def _p1_mag(w):
    return P1_K / math.hypot(1.0, P1_T1 * w) / math.hypot(1.0, P1_T2 * w)


P1_W1 = brentq(lambda w: _p1_phase(w) + math.pi, 1e-6, 2.0, xtol=1e-15, rtol=1e-15)
P1_W2 = brentq(lambda w: _p1_phase(w) + 0.5 * math.pi, 1e-6, 2.0, xtol=1e-15, rtol=1e-15)
P1_KU = 1.0 / _p1_mag(P1_W1)
P1_KU2 = P1_W2 / _p1_mag(P1_W2)  # ultimate gain of G/s


def test_reference_frequencies_match_method_table():
    assert P1_W1 == pytest.approx(0.387816, rel=1e-5)
    assert P1_KU == pytest.approx(2.534264, rel=1e-5)
    assert P1_W2 == pytest.approx(0.131322, rel=1e-5)
    assert P1_KU2 == pytest.approx(0.112058, rel=1e-4)


# --- freeze -> gain_pretest -------------------------------------------------------------------


@pytest.mark.parametrize("step_sign", [1.0, -1.0])
def test_freeze_holds_then_steps_the_relay_with_y0_the_mean(step_sign):
    tp = params(freeze_time=1.0)
    st = state(step_sign=step_sign, plant_sign=1.0)
    st[0]["steady"][:] = 5.0  # garbage that the transition must clear
    st[0]["response_scans"] = 17
    pvs = [1.0 + 0.01 * math.sin(0.7 * j) for j in range(1, 101)]

    def each(j, st, pv):
        if j < 100:
            assert st[0]["relay_out"] == 0.0

    nxt, j = drive(phase_freeze, Phase.FREEZE, st, tp, lambda j: pvs[j - 1], 1000, each)
    assert nxt == Phase.GAIN_PRETEST
    assert j == 100  # 100 scans of 0.01 s = freeze_time
    assert st[0]["y0"] == pytest.approx(np.mean(pvs), rel=1e-14)
    assert st[0]["relay_out"] == step_sign * B
    assert np.all(st[0]["steady"] == 0.0)
    assert st[0]["response_scans"] == 0


def test_freeze_time_zero_leaves_on_the_first_scan():
    tp = params(freeze_time=0.0)
    st = state(step_sign=1.0)
    assert scan(phase_freeze, st, tp, 3.5) == Phase.GAIN_PRETEST
    assert st[0]["y0"] == 3.5


# --- gain_pretest -> dead_time -------------------------------------------------------------------


def _first_order_response(y0, K, step, theta, tau):
    """pv after an input step ``step`` at t = 0: first order with dead time (t = j h)."""

    def pv(j):
        t = j * H
        if t <= theta:
            return y0
        return y0 + K * step * (1.0 - math.exp(-(t - theta) / tau))

    return pv


@pytest.mark.parametrize("K, step_sign", [(2.5, 1.0), (-1.5, 1.0), (0.8, -1.0), (-3.0, -1.0)])
def test_gain_pretest_waits_for_steady_state_then_gives_K(K, step_sign):
    y0, theta, tau = 1.0, 2.0, 4.0
    tp = params(steady_window=1.0, steady_tol=1e-4, pretest_timeout=3600.0)
    st = state(y0=y0, step_sign=step_sign, plant_sign=1.0, relay_out=step_sign * B)
    pv = _first_order_response(y0, K, step_sign * B, theta, tau)

    def each(j, st, pv_j):
        if st[0]["phase_scans"] == j and st[0]["K"] == 0.0:
            assert st[0]["relay_out"] == step_sign * B  # the relay stays on while waiting

    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, 200_000, each)
    assert nxt == Phase.DEAD_TIME
    s = st[0]
    # the first sample that moved is j = 201 (t = 2.01 s > theta)
    assert s["response_scans"] == 201
    assert s["K"] == pytest.approx(K, rel=1e-6)
    assert s["plant_sign"] == math.copysign(1.0, K)
    assert s["relay_out"] == 0.0
    assert s["pretest_duration"] == pytest.approx(j * H, rel=1e-12)
    # it waited for the settling: at least a few time constants after the response
    assert j * H > theta + 5.0 * tau
    assert s["edge_y"] == pv(j)
    assert s["edge_final"] == pytest.approx(y0 + K * step_sign * B, rel=1e-9)
    assert s["edge_rate"] == pytest.approx(1.0 / tau, rel=1e-6)


def test_gain_pretest_stays_while_not_steady():
    # a slow ramp after the response: never steady within the scans fed
    tp = params(steady_window=1.0, pretest_timeout=3600.0)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    nxt, _ = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, lambda j: 1e-3 * j, 20_000)
    assert nxt == Phase.GAIN_PRETEST
    assert st[0]["steady"][SS_COUNT] > 100  # windows were evaluated, none was steady
    assert st[0]["relay_out"] == B


@pytest.mark.parametrize("name, pv", [("no response", lambda j: 0.0), ("ramp", lambda j: 1e-3 * j)])
def test_gain_pretest_timeout_gives_no_steady_state(name, pv):
    tp = params(pretest_timeout=5.0)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_STEADY_STATE
    assert 500 <= j <= 502  # just after 5 s


# --- dead_time -> relay1 ----------------------------------------------------------------------


def _dead_time_state(**kw):
    fields = dict(
        y0=1.0, K=2.0, step_sign=1.0, plant_sign=1.0, edge_y=1.2, edge_final=1.2,
        edge_rate=0.0, pretest_duration=50.0, relay_out=0.0,
    )
    fields.update(kw)
    st = state(**fields)
    st[0]["lc"][:] = 9.0  # garbage the transition must reset
    st[0]["cycle"][:] = 9.0
    return st


@pytest.mark.parametrize("k_first", [301, 42, 1])
def test_dead_time_at_the_first_sample_beyond_the_threshold(k_first):
    tp = params(dead_time_threshold=1e-7, dead_time_timeout=0.0)
    st = _dead_time_state()

    def pv(j):
        if j < k_first:
            return 1.2 + (1e-9 if j % 2 else -1e-9)  # below the threshold 1e-7 * |K B|
        return 1.2 - 0.2 * (1.0 - math.exp(-(j - k_first + 1) * H / 4.0))

    def each(j, st, pv_j):
        assert st[0]["relay_out"] == 0.0

    nxt, j = drive(phase_dead_time, Phase.DEAD_TIME, st, tp, pv, 10_000, each)
    assert nxt == Phase.RELAY1
    assert j == k_first
    assert st[0]["dead_time"] == pytest.approx((k_first - 1) * H, abs=1e-12)
    # the cycle and limit-cycle-delay detectors are reset for the relay phase
    assert st[0]["cycle"][CY_T_UP] == -1.0 and st[0]["cycle"][CY_STARTED] == 0.0
    assert st[0]["lc"][LC_Y_PREV] == pv(j)
    assert math.isnan(st[0]["lc"][LC_DELAY])


def test_dead_time_ignores_a_deviation_in_the_wrong_direction():
    tp = params()
    st = _dead_time_state()

    def pv(j):
        if j < 200:
            return 1.2 + 1e-3 * j  # moving away from y0: not the response to the falling edge
        return 1.0

    nxt, j = drive(phase_dead_time, Phase.DEAD_TIME, st, tp, pv, 10_000)
    assert nxt == Phase.RELAY1
    assert j == 200


def test_dead_time_reverse_acting_plant():
    # K < 0: pv was below y0 in the pretest and rises back after the falling edge
    tp = params()
    st = _dead_time_state(K=-2.0, plant_sign=-1.0, edge_y=0.8, edge_final=0.8)

    def pv(j):
        return 0.8 if j < 151 else 0.8 + 1e-4 * (j - 150)

    nxt, j = drive(phase_dead_time, Phase.DEAD_TIME, st, tp, pv, 10_000)
    assert nxt == Phase.RELAY1
    assert st[0]["dead_time"] == pytest.approx(1.5, abs=1e-12)


def test_dead_time_follows_the_settling_still_going_on_at_the_edge():
    # pv was still approaching 1.2 at rate 0.5/s when the relay fell: that continuation is
    # not a response; the response starts at sample 251
    tp = params()
    st = _dead_time_state(edge_y=1.19, edge_final=1.2, edge_rate=0.5)

    def trend(j):
        return 1.2 - 0.01 * math.exp(-0.5 * j * H)

    def pv(j):
        return trend(j) if j < 251 else trend(j) - 1e-3 * (j - 250)

    nxt, j = drive(phase_dead_time, Phase.DEAD_TIME, st, tp, pv, 10_000)
    assert nxt == Phase.RELAY1
    assert j == 251
    assert st[0]["dead_time"] == pytest.approx(2.5, abs=1e-12)


@pytest.mark.parametrize("timeout, pretest, t_limit", [(0.0, 5.0, 5.0), (2.0, 50.0, 2.0)])
def test_dead_time_timeout_gives_no_response(timeout, pretest, t_limit):
    tp = params(dead_time_timeout=timeout)
    st = _dead_time_state(pretest_duration=pretest)
    nxt, j = drive(phase_dead_time, Phase.DEAD_TIME, st, tp, lambda j: 1.2, 100_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_RESPONSE
    assert t_limit <= j * H <= t_limit + 2.5 * H


# --- cycle phases with a synthetic sine ------------------------------------------------------

Y0 = 1.0
PERIOD = 2.37
W = 2.0 * math.pi / PERIOD
AMP = 0.05


def _cycle_state(**kw):
    fields = dict(y0=Y0, K=2.0, plant_sign=1.0, step_sign=1.0, pretest_duration=100.0)
    fields.update(kw)
    st = state(**fields)
    return st


def _sine_pv(amplitude=AMP, growth=0.0):
    """pv whose error signal plant_sign*(y0 - pv) is amplitude*e^{growth t} sin(w t)."""
    return lambda j: Y0 - amplitude * math.exp(growth * j * H) * math.sin(W * j * H)


def test_relay1_converges_to_sat_relay1_with_Ku1_and_slope1():
    tp = params(relay_hysteresis=0.0, min_cycles=4, sat_slope_factor=1.15)
    st = _cycle_state(tune_scans=5000)  # the test is already some scans old
    pv = _sine_pv()

    def each(j, st, pv_j):
        if st[0]["phase_scans"] == j and st[0]["Ku1"] == 0.0:
            s = Y0 - pv_j
            if s != 0.0:  # s == 0 holds the previous output
                assert st[0]["relay_out"] == (B if s > 0.0 else -B)  # no hysteresis: sign

    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, pv, 50_000, each)
    assert nxt == Phase.SAT_RELAY1
    s = st[0]
    assert s["amplitude1"] == pytest.approx(AMP, rel=1e-4)
    assert s["Ku1"] == pytest.approx(4.0 * B / (math.pi * s["amplitude1"]), rel=1e-14)
    assert s["slope1"] == pytest.approx(1.15 * s["Ku1"], rel=1e-14)
    assert s["period1_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)
    # relay switches at the zero crossings of the error; pv's slope reverses a quarter
    # period later
    assert s["limit_cycle_delay"] == pytest.approx(PERIOD / 4.0, abs=2.0 * H)
    # the cycle detector is ready for the next phase
    assert s["cycle"][CY_STARTED] == 0.0 and s["cycle"][CY_T_UP] == -1.0
    assert j * H < 7.0 * PERIOD


def test_relay1_reverse_acting_plant_uses_the_sign_in_the_error():
    tp = params()
    st = _cycle_state(K=-2.0, plant_sign=-1.0)
    # error = -(y0 - pv) = AMP sin(wt)
    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp,
                   lambda j: Y0 + AMP * math.sin(W * j * H), 50_000)
    assert nxt == Phase.SAT_RELAY1
    assert st[0]["amplitude1"] == pytest.approx(AMP, rel=1e-4)


def test_relay1_without_oscillation_times_out_with_no_oscillation():
    tp = params(cycle_timeout_factor=10.0)
    st = _cycle_state(pretest_duration=1.0)
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, lambda j: Y0 - 0.01, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION
    assert 1000 <= j <= 1002  # just after 10 * pretest_duration


def test_relay1_growing_oscillation_exceeds_the_cycle_budget():
    tp = params(min_cycles=4, max_cycles=8)
    st = _cycle_state(pretest_duration=1e6)
    growth = math.log(1.1) / PERIOD
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, _sine_pv(growth=growth), 50_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION
    assert st[0]["cycle"][CY_N] == 8
    assert j * H < 10.0 * PERIOD


def test_sat_relay1_converges_to_relay2_with_omega1():
    tp = params()
    slope = 30.0  # slope * AMP > B: the saturation relay clips at the peaks
    st = _cycle_state(slope1=slope, integrator=7.0)

    def each(j, st, pv_j):
        if st[0]["phase_scans"] == j and st[0]["omega1"] == 0.0:
            assert st[0]["relay_out"] == saturation_relay(Y0 - pv_j, slope, B)

    nxt, j = drive(phase_sat_relay1, Phase.SAT_RELAY1, st, tp, _sine_pv(), 50_000, each)
    assert nxt == Phase.RELAY2
    s = st[0]
    assert s["period1"] == pytest.approx(PERIOD, abs=1e-3 * H)
    assert s["omega1"] == pytest.approx(2.0 * math.pi / s["period1"], rel=1e-15)
    assert s["integrator"] == 0.0  # the second experiment starts from a clean integrator
    assert s["cycle"][CY_T_UP] == -1.0


def test_sat_relay1_budget_exceeded_gives_no_oscillation():
    tp = params(cycle_timeout_factor=2.0)
    st = _cycle_state(slope1=30.0, pretest_duration=3.0)
    nxt, j = drive(phase_sat_relay1, Phase.SAT_RELAY1, st, tp, lambda j: Y0, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION
    assert 600 <= j <= 602


def _integral_sine_pv(amplitude=AMP):
    """pv whose integrated error sum(e h) is about amplitude*sin(w t): e = amplitude*w*cos."""
    return lambda j: Y0 - amplitude * W * math.cos(W * j * H)


def test_relay2_on_the_integrated_error_converges_to_sat_relay2_with_Ku2():
    tp = params(relay_hysteresis=0.05)  # the integrated loop uses no hysteresis
    st = _cycle_state(integrator=0.0)
    pv = _integral_sine_pv()
    z = [0.0]

    def each(j, st, pv_j):
        z[0] += (Y0 - pv_j) * H
        assert st[0]["integrator"] == pytest.approx(z[0], rel=1e-12, abs=1e-15)
        if st[0]["phase_scans"] == j and st[0]["Ku2"] == 0.0 and z[0] != 0.0:
            assert st[0]["relay_out"] == (B if z[0] > 0.0 else -B)

    nxt, j = drive(phase_relay2, Phase.RELAY2, st, tp, pv, 50_000, each)
    assert nxt == Phase.SAT_RELAY2
    s = st[0]
    assert s["amplitude2"] == pytest.approx(AMP, rel=1e-3)
    assert s["Ku2"] == pytest.approx(4.0 * B / (math.pi * s["amplitude2"]), rel=1e-14)
    assert s["slope2"] == pytest.approx(tp[0]["sat_slope_factor"] * s["Ku2"], rel=1e-14)
    assert s["period2_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)
    assert s["cycle"][CY_T_UP] == -1.0


def test_relay2_budget_exceeded_gives_no_oscillation():
    tp = params(cycle_timeout_factor=1.0)
    st = _cycle_state(pretest_duration=4.0)
    nxt, j = drive(phase_relay2, Phase.RELAY2, st, tp, lambda j: Y0 - 1e-3, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION
    assert 400 <= j <= 402


def test_sat_relay2_converges_to_compute_with_omega2():
    tp = params()
    slope = 3.0
    st = _cycle_state(slope2=slope, integrator=0.0)
    z = [0.0]

    def each(j, st, pv_j):
        z[0] += (Y0 - pv_j) * H
        if st[0]["phase_scans"] == j and st[0]["omega2"] == 0.0:
            assert st[0]["relay_out"] == saturation_relay(z[0], slope, B)

    nxt, j = drive(phase_sat_relay2, Phase.SAT_RELAY2, st, tp, _integral_sine_pv(), 50_000, each)
    assert nxt == Phase.COMPUTE
    s = st[0]
    assert s["period2"] == pytest.approx(PERIOD, abs=1e-3 * H)
    assert s["omega2"] == pytest.approx(2.0 * math.pi / s["period2"], rel=1e-15)
    assert s["relay_out"] == 0.0


def test_sat_relay2_budget_exceeded_gives_no_oscillation():
    tp = params(min_cycles=3, max_cycles=5)
    st = _cycle_state(slope2=3.0, pretest_duration=1e6)
    growth = math.log(1.2) / PERIOD
    nxt, _ = drive(phase_sat_relay2, Phase.SAT_RELAY2, st, tp,
                   lambda j: Y0 - AMP * W * math.exp(growth * j * H) * math.cos(W * j * H),
                   50_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION


# --- the cycle phases in a closed loop with plant 1 ---------------------------------------------


def test_cycle_phases_in_closed_loop_with_plant_1_measure_w1_and_w2():
    """relay1 -> sat_relay1 -> relay2 -> sat_relay2 -> compute on the exact discrete plant."""
    dp = discretize(PlantSpec.from_factored(P1_K, (P1_T1, P1_T2), delay=P1_THETA), H)
    u0 = 0.5
    ps = dp.new_state(u0)
    tp = params(relay_hysteresis=0.0)
    y0 = P1_K * u0
    st = _cycle_state(y0=y0, K=P1_K, pretest_duration=200.0, dead_time=P1_THETA)
    st[0]["phase"] = Phase.RELAY1
    seen = [Phase.RELAY1]
    for _ in range(200_000):
        y = plant_output(dp.c, dp.d, dp.delay_samples, dp.has_fraction, ps.x, ps.ring, ps.head)
        st["phase_scans"] += 1
        st["tune_scans"] += 1
        nxt = int(run_phase(st[0], tp[0], y, float(st[0]["tune_scans"]) * H, H))
        assert st[0]["error_id"] == ErrorId.NONE
        if nxt != st[0]["phase"]:
            seen.append(nxt)
            st[0]["phase"] = nxt
            st[0]["phase_scans"] = 0
        if nxt == Phase.COMPUTE:
            break
        plant_advance(dp.ad, dp.b_early, dp.b_late, dp.delay_samples, ps.x, ps.ring, ps.head,
                      u0 + st[0]["relay_out"])
    assert seen == [Phase.RELAY1, Phase.SAT_RELAY1, Phase.RELAY2, Phase.SAT_RELAY2,
                    Phase.COMPUTE]
    s = st[0]
    # METHOD.md: the saturation relay leaves w1 about -0.11 %, w2 about -0.37 % low
    assert s["omega1"] == pytest.approx(P1_W1, rel=3e-3)
    assert s["omega2"] == pytest.approx(P1_W2, rel=6e-3)
    # the ideal relay's describing function is biased, but only by some per cent
    assert s["Ku1"] == pytest.approx(P1_KU, rel=0.1)
    assert s["Ku2"] == pytest.approx(P1_KU2, rel=0.1)
    # the limit-cycle delay of an SOPDT plant is longer than its dead time
    assert s["limit_cycle_delay"] > P1_THETA


# --- compute -> refine / tune -------------------------------------------------------------------


def _compute_state(**kw):
    fields = dict(K=P1_K, Ku1=P1_KU, omega1=P1_W1, omega2=P1_W2, dead_time=P1_THETA)
    fields.update(kw)
    return state(**fields)


@pytest.mark.parametrize("refine, expected", [(True, Phase.REFINE), (False, Phase.TUNE)])
def test_compute_closed_form_then_refine_or_tune(refine, expected):
    tp = params(refine=refine)
    st = _compute_state(relay_out=0.3)
    assert scan(phase_compute, st, tp, 0.0) == expected
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    assert s["relay_out"] == 0.0
    assert s["theta"] == P1_THETA and s["theta_source"] == THETA_PRETEST
    assert s["a"] == pytest.approx(P1_T1 * P1_T2, rel=1e-9)
    assert s["b"] == pytest.approx(P1_T1 + P1_T2, rel=1e-9)
    assert s["T1"] == pytest.approx(P1_T1, rel=1e-9)
    assert s["T2"] == pytest.approx(P1_T2, rel=1e-9)
    assert s["form"] == ModelForm.OVERDAMPED
    Tm, theta_c = critically_damped(P1_K, P1_KU, P1_W1)
    assert (s["Tm"], s["theta_c"]) == pytest.approx((Tm, theta_c), rel=1e-14)
    assert 0.0 < s["theta_c"] < P1_THETA
    assert s["omega1_eff"] == P1_W1 and s["omega2_eff"] == P1_W2
    assert s["refine_iter"] == 0 and s["refined"] == 0


def test_compute_reverse_acting_plant_uses_abs_K_for_the_critical_model():
    tp = params()
    st = _compute_state(K=-P1_K)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    Tm, theta_c = critically_damped(P1_K, P1_KU, P1_W1)
    assert st[0]["theta_c"] == pytest.approx(theta_c, rel=1e-14)
    assert st[0]["T1"] == pytest.approx(P1_T1, rel=1e-9)


@pytest.mark.parametrize(
    "dead_time, omega1, omega2",
    [
        (5.0, P1_W1, P1_W2),  # too long a dead time for these frequencies: a < 0
        (P1_THETA, P1_W1, P1_W1),  # singular
        (P1_THETA, P1_W1, math.nan),
        (P1_THETA, -P1_W1, P1_W2),
        (0.0, P1_W1, P1_W2),
    ],
)
def test_compute_inconsistent_measurements(dead_time, omega1, omega2):
    tp = params()
    st = _compute_state(dead_time=dead_time, omega1=omega1, omega2=omega2)
    assert scan(phase_compute, st, tp, 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT


# --- refine -> tune ----------------------------------------------------------------------------


def _measure_model(K, theta, a, b, tp, ku2, period1_guess, period2_guess):
    """The experiment's measurements of the SOPDT model itself (self-consistent)."""
    tpr = tp[0]
    p1r, a1, lc = model_cycle(K, theta, a, b, H, LOOP_RELAY, 0.0, B, tpr["relay_hysteresis"],
                              period1_guess, tpr)
    ku1 = 4.0 * B / (math.pi * a1)
    slope1 = tpr["sat_slope_factor"] * ku1
    p1, _, _ = model_cycle(K, theta, a, b, H, LOOP_SATURATION, slope1, B, 0.0, p1r, tpr)
    slope2 = tpr["sat_slope_factor"] * ku2
    p2, _, _ = model_cycle(K, theta, a, b, H, LOOP_SATURATION_INTEGRAL, slope2, B, 0.0,
                           period2_guess, tpr)
    return dict(
        K=K, dead_time=theta, amplitude1=a1, Ku1=ku1, period1_relay=p1r, slope1=slope1,
        period1=p1, omega1=2.0 * math.pi / p1, slope2=slope2, period2=p2,
        omega2=2.0 * math.pi / p2, limit_cycle_delay=lc,
    )


_P1_MEAS = {}


def p1_measurements():
    if not _P1_MEAS:
        tp = params()
        _P1_MEAS.update(
            _measure_model(P1_K, P1_THETA, P1_T1 * P1_T2, P1_T1 + P1_T2, tp, P1_KU2,
                           2.0 * math.pi / P1_W1, 2.0 * math.pi / P1_W2)
        )
    return dict(_P1_MEAS)


def _refine_from(meas, tp, max_calls=100):
    """Compute, then refine scans until it leaves; (next phase, refine calls, state)."""
    st = state(**meas)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    for n in range(1, max_calls + 1):
        nxt = scan(phase_refine, st, tp, 0.0)
        if nxt != Phase.REFINE:
            return nxt, n, st
    return Phase.REFINE, max_calls, st


def test_model_measurements_show_the_relay_bias():
    m = p1_measurements()
    # the saturation relay is close to the true crossover, but biased low
    assert m["omega1"] == pytest.approx(P1_W1, rel=3e-3)
    assert m["omega1"] < P1_W1
    assert m["omega2"] == pytest.approx(P1_W2, rel=6e-3)


def test_refine_converges_to_the_true_model_from_its_own_measurements():
    tp = params(refine=True, refine_max_iter=30, refine_tol=1e-5)
    nxt, n, st = _refine_from(p1_measurements(), tp)
    s = st[0]
    assert nxt == Phase.TUNE
    assert s["error_id"] == ErrorId.NONE
    assert s["refined"] == 1
    assert s["refine_iter"] == n
    assert s["high_order"] == 0
    assert s["theta_source"] == THETA_PRETEST
    assert s["rtheta"] == P1_THETA
    assert s["ra"] == pytest.approx(P1_T1 * P1_T2, rel=1e-4)
    assert s["rb"] == pytest.approx(P1_T1 + P1_T2, rel=1e-4)
    assert s["rT1"] == pytest.approx(P1_T1, rel=1e-4)
    assert s["rT2"] == pytest.approx(P1_T2, rel=1e-4)
    assert s["rform"] == ModelForm.OVERDAMPED
    # the closed form from the biased frequencies was clearly worse
    assert abs(s["T1"] / P1_T1 - 1.0) > 10.0 * abs(s["rT1"] / P1_T1 - 1.0)
    # the model's limit-cycle delay equals the measured one: same model
    assert s["lc_delay_model"] == pytest.approx(s["limit_cycle_delay"], abs=1.5 * H)


def test_refine_iteration_stays_in_refine_and_shifts_the_frequencies():
    tp = params(refine_max_iter=30)
    m = p1_measurements()
    st = state(**m)
    scan(phase_compute, st, tp, 0.0)
    assert scan(phase_refine, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    assert s["refine_iter"] == 1 and s["refined"] == 0
    # the model's saturation cycles are as biased as the measurement: w_eff moves up
    assert s["omega1_eff"] > m["omega1"]
    assert s["omega2_eff"] > m["omega2"]


def test_refine_budget_ends_in_tune_unconverged():
    tp = params(refine_max_iter=1, refine_tol=1e-5)
    nxt, n, st = _refine_from(p1_measurements(), tp)
    assert nxt == Phase.TUNE
    assert n == 1
    assert st[0]["refined"] == 0
    assert st[0]["refine_iter"] == 1
    assert st[0]["error_id"] == ErrorId.NONE


def test_refine_dead_time_rule_takes_the_limit_cycle_delay():
    # the pretest saw a short dead time (1.5 s) but the relay cycle says otherwise
    m = p1_measurements()
    m.update(dead_time=1.5, limit_cycle_delay=2.3)
    tp = params()
    st = state(**m)
    scan(phase_compute, st, tp, 0.0)
    assert st[0]["theta_c"] > 2.3  # below the cap
    assert scan(phase_refine, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    assert s["high_order"] == 1
    assert s["theta_source"] == THETA_LIMIT_CYCLE
    assert s["theta"] == 2.3 and s["rtheta"] == 2.3
    a, b = solve_ab(2.3, m["omega1"], m["omega2"])
    assert (s["a"], s["b"]) == pytest.approx((a, b), rel=1e-14)


def test_refine_dead_time_rule_caps_at_theta_c():
    m = p1_measurements()
    m.update(dead_time=2.0)  # measured limit-cycle delay 3.88 s > theta_c ~ 2.47 s
    tp = params()
    st = state(**m)
    scan(phase_compute, st, tp, 0.0)
    theta_c = st[0]["theta_c"]
    assert 2.0 < theta_c < m["limit_cycle_delay"]
    assert scan(phase_refine, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    assert s["high_order"] == 1
    assert s["theta_source"] == THETA_CRITICAL_CAP
    assert s["theta"] == theta_c and s["rtheta"] == theta_c


def test_refine_theta_source_matches_the_theta_used_when_the_cap_is_below_the_dead_time():
    # The mismatch rule fires (measured limit-cycle delay twice the model's), but the cap
    # theta_c is below the pretest dead time, so the dead time is kept. The model is then
    # still based on the pretest dead time and theta_source must say so.
    m = p1_measurements()
    m["limit_cycle_delay"] *= 2.0
    tp = params()
    nxt, _, st = _refine_from(m, tp)
    s = st[0]
    assert nxt == Phase.TUNE
    assert s["theta"] == P1_THETA  # the pretest dead time was kept
    assert s["theta_source"] == THETA_PRETEST


def test_refine_dead_time_rule_with_inconsistent_model_fails():
    # a low Ku1 puts theta_c near pi/w1; a long limit-cycle delay then gives a < 0
    m = p1_measurements()
    m.update(Ku1=0.6, amplitude1=4.0 * B / (math.pi * 0.6), limit_cycle_delay=5.5)
    tp = params()
    st = state(**m)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    assert st[0]["theta_c"] > 5.5
    assert scan(phase_refine, st, tp, 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT


# --- tune -> idle ------------------------------------------------------------------------------


def _tune_state(**kw):
    fields = dict(
        K=P1_K, theta=3.0, a=20.5, b=12.1, Ku1=2.37, omega1=0.3874, refined=1,
        rtheta=3.0, ra=20.0, rb=12.0, relay_out=0.2,
    )
    fields.update(kw)
    return state(**fields)


@pytest.mark.parametrize(
    "refined, from_refined, model",
    [(1, True, (3.0, 20.0, 12.0)), (1, False, (3.0, 20.5, 12.1)), (0, True, (3.0, 20.5, 12.1))],
)
def test_tune_from_the_chosen_model(refined, from_refined, model):
    tp = params(rule="simc", tau_c=0.0, tune_from_refined=from_refined)
    st = _tune_state(refined=refined)
    assert scan(phase_tune, st, tp, 0.0) == Phase.IDLE
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    assert s["relay_out"] == 0.0
    theta, a, b = model
    expected = tune(RULE_SIMC, P1_K, theta, a, b, 0.0, 2.37, 2.0 * math.pi / 0.3874)
    assert (s["new_kp"], s["new_ti"], s["new_td"]) == pytest.approx(expected, rel=1e-15)


def test_tune_simc_of_the_true_plant_1_model():
    tp = params(rule="simc", tau_c=0.0)
    st = _tune_state()
    scan(phase_tune, st, tp, 0.0)
    # Kc = 10/(2*6), tauI = 10, tauD = 2 -> ideal Kp = 1, Ti = 12, Td = 20/12
    s = st[0]
    assert (s["new_kp"], s["new_ti"], s["new_td"]) == pytest.approx((1.0, 12.0, 20.0 / 12.0))


def test_tune_ziegler_nichols_uses_Ku1_and_the_saturation_period():
    tp = params(rule="zn")
    st = _tune_state()
    assert scan(phase_tune, st, tp, 0.0) == Phase.IDLE
    tu = 2.0 * math.pi / 0.3874
    expected = tune(RULE_ZN, P1_K, 3.0, 20.0, 12.0, 0.0, 2.37, tu)
    s = st[0]
    assert (s["new_kp"], s["new_ti"], s["new_td"]) == pytest.approx(expected, rel=1e-15)
    assert s["new_kp"] == pytest.approx(0.6 * 2.37)
    assert s["new_ti"] == pytest.approx(tu / 2.0)


@pytest.mark.parametrize("field", ["a", "b", "K"])
def test_tune_invalid_model_gives_measurements_inconsistent(field):
    tp = params(tune_from_refined=False)
    st = _tune_state(**{field: math.nan})
    assert scan(phase_tune, st, tp, 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT


def test_run_phase_dispatches_and_rejects_idle():
    tp = params(freeze_time=1.0)
    st = state(phase=Phase.FREEZE, step_sign=1.0)
    assert scan(run_phase, st, tp, 1.0) == Phase.FREEZE
    assert st[0]["y_sum"] == 1.0
    st = state(phase=Phase.IDLE)
    assert scan(run_phase, st, tp, 1.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.PARAMETER_INVALID
