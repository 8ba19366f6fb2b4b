"""The tuning phases, one transition at a time, from hand-built state records; and the fit of
the recorded pretest (autotuner.step_fit) that the compute and refine phases use when noisy.

Each phase function is called once per scan the way the block calls it: ``phase_scans`` and
``tune_scans`` are incremented first, then ``phase_xxx(st, tp, pv, t, h)`` with the record
views ``state[0]`` and ``params[0]``.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from autotuner.detectors import (
    CY_N,
    CY_P_LAST,
    CY_STARTED,
    CY_T_UP,
    LC_DELAY,
    LC_Y_PREV,
    MA_MAX,
    MA_SLOTS,
    NOISY_HALF,
    SS_COUNT,
    SS_FINAL_LAST,
    SS_SCALE,
    cycle_reset,
    moving_average,
    moving_average_reset,
)
from autotuner.enums import Candidate, ErrorId, ModelForm, Phase, WarningBit
from autotuner.identify import (
    THETA_CRITICAL_CAP,
    THETA_LIMIT_CYCLE,
    THETA_PRETEST,
    THETA_STEP_FIT,
    critically_damped,
    solve_ab,
)
from autotuner.oe_fit import (
    FIT_DONE,
    FIT_K,
    FIT_LEAD,
    FIT_LNA,
    FIT_LNB,
    FIT_NP,
    FIT_SSE,
    FIT_SST,
    FIT_THETA,
    OE_COUNT,
    OE_LIMIT,
    oe_record_reset,
    oe_sst,
)
from autotuner.phases import (
    AMPLITUDE_STEP,
    FILTER_SHARE,
    FILTER_TARGET,
    FREEZE_NOISE_SCANS,
    MIN_PERIOD_SCANS,
    RELAY_DELAY_SCANS,
    RESOLVED_PRETEST_SCANS,
    SCANS_PER_PERIOD,
    SHORT_CYCLES_NOISY,
    SHORT_CYCLES_RELAY2_NOISY,
    SHORT_PERIOD_TOL,
    UNSETTLED_TIMEOUT_FACTOR,
    _amplitude_dead_time,
    _fit_start,
    _keep_better_gain_model,
    _step_fit_scan,
    phase_compute,
    phase_dead_time,
    phase_fit,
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
from autotuner.records import RECORD_BLOCKS, TUNER_STATE, new_record
from autotuner.refine import Loop, model_cycle
from autotuner.relay import ideal_relay, saturation_relay
from autotuner.settings import PidSettings, TunerSettings
from autotuner.step_fit import (
    REC_COUNT,
    REC_DECIM,
    REC_SLOTS,
    TAIL_NOISE_MIN,
    fit_pretest,
    record_reset,
    record_sample,
    record_tail_noise,
    refit_pretest,
)
from autotuner.tuning import RULE_SIMC, RULE_ZN, tune
from plant_sim.kernel import advance, output
from plant_sim.model import PlantSpec, discretize

H = 0.01
B = 0.1


def params(**kw):
    """Tuner parameters; the paper profile unless told (its sequence runs every phase: the
    short profile's transitions are tested with profile="short")."""
    kw.setdefault("sample_time", H)
    kw.setdefault("relay_amplitude", B)
    kw.setdefault("profile", "paper")
    return TunerSettings(**kw).to_record()


def state(**fields):
    """A state record as the block leaves it for the phase under test: detectors and record
    reset, results not measured yet (NaN), no noise and no filter, the PID's default
    derivative filter N (as _start_test sets)."""
    st = new_record(TUNER_STATE)
    cycle_reset(st[0]["cycle"])
    record_reset(st[0]["record_info"])
    defaults = dict(dead_time=math.nan, K_pretest=math.nan, noise_std=0.0, filter_scans=1,
                    hysteresis=0.0, deriv_filter=PidSettings().deriv_filter)
    defaults.update(fields)
    for k, v in defaults.items():
        st[0][k] = v
    return st


def scan(fn, st, tp, pv, h=H):
    """One scan of phase function fn, counted as the block counts it; returns the next phase."""
    st["phase_scans"] += 1
    st["tune_scans"] += 1
    t = float(st[0]["tune_scans"]) * h
    return int(fn(st[0], tp[0], pv, t, h))


def drive(fn, stay, st, tp, pv_of_j, max_scans, each=None, h=H):
    """Scan fn (sample time h [s]) while it returns ``stay``; pv_of_j(j) gives pv at phase scan
    j (1-based).

    Returns (next phase, j of the scan that left). ``each(j, st, pv)`` runs after every scan."""
    for _ in range(max_scans):
        j = int(st[0]["phase_scans"]) + 1
        pv = pv_of_j(j)
        nxt = scan(fn, st, tp, pv, h)
        if each is not None:
            each(j, st, pv)
        if nxt != stay:
            return nxt, j
    return stay, max_scans


def white(n, sigma, seed):
    """Reproducible white noise of standard deviation sigma."""
    return sigma * np.random.default_rng(seed).standard_normal(n)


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
    s = st[0]
    assert s["y0"] == pytest.approx(np.mean(pvs), rel=1e-14)
    # the noise estimate: standard deviation of the sample differences over sqrt 2
    d = np.diff(pvs)
    assert s["noise_std"] == pytest.approx(math.sqrt(np.sum(d * d) / (2.0 * 99)), rel=1e-12)
    assert s["relay_out"] == step_sign * B
    assert np.all(s["steady"][:SS_FINAL_LAST] == 0.0)  # reset: no extrapolation yet
    assert math.isnan(s["steady"][SS_FINAL_LAST])
    assert s["response_scans"] == 0
    # pv is recorded from the first freeze scan; the step comes after the last one
    assert s["record_scans"] == 100 and s["record_info"][REC_COUNT] == 100
    assert np.array_equal(s["record"][:100], pvs)
    assert s["step_scan"] == 99


def test_freeze_restarts_the_record():
    tp = params(freeze_time=0.5)
    st = state(step_sign=1.0, record_scans=1234)
    st[0]["record_info"][REC_COUNT] = 99.0
    st[0]["record_info"][REC_DECIM] = 8.0
    nxt, j = drive(phase_freeze, Phase.FREEZE, st, tp, lambda j: 2.0 + j, 100)
    assert (nxt, j) == (Phase.GAIN_PRETEST, 50)
    assert st[0]["record_scans"] == 50
    assert st[0]["record_info"][REC_DECIM] == 1.0
    assert np.array_equal(st[0]["record"][:5], [3.0, 4.0, 5.0, 6.0, 7.0])


def test_freeze_time_zero_leaves_after_three_scans_of_a_still_pv():
    # the noise estimate needs sample differences: at least three scans, whatever freeze_time
    tp = params(freeze_time=0.0)
    st = state(step_sign=1.0)
    assert scan(phase_freeze, st, tp, 3.5) == Phase.FREEZE
    assert scan(phase_freeze, st, tp, 3.5) == Phase.FREEZE
    assert st[0]["relay_out"] == 0.0
    assert scan(phase_freeze, st, tp, 3.5) == Phase.GAIN_PRETEST
    assert st[0]["y0"] == 3.5 and st[0]["noise_std"] == 0.0
    assert st[0]["relay_out"] == B


@pytest.mark.parametrize("freeze_time", [0.0, 0.2])
def test_a_noisy_freeze_lasts_until_its_noise_estimate_rests_on_enough_scans(freeze_time):
    # with noise, a freeze shorter than FREEZE_NOISE_SCANS scans goes on to that many: the
    # estimate from a few differences can be half the noise, and the pretest's response
    # threshold (5 sigma) would then be crossed by the noise itself
    tp = params(freeze_time=freeze_time)
    st = state(step_sign=1.0)
    pvs = 3.5 + white(200, 0.1, 3)
    nxt, j = drive(phase_freeze, Phase.FREEZE, st, tp, lambda j: pvs[j - 1], 200)
    assert (nxt, j) == (Phase.GAIN_PRETEST, FREEZE_NOISE_SCANS)
    d = np.diff(pvs[:FREEZE_NOISE_SCANS])
    assert st[0]["noise_std"] == pytest.approx(math.sqrt(np.sum(d * d) / (2.0 * d.size)),
                                               rel=1e-12)
    assert st[0]["y0"] == pytest.approx(np.mean(pvs[:FREEZE_NOISE_SCANS]), rel=1e-14)


def test_default_freeze_time_is_ten_seconds():
    assert TunerSettings().freeze_time == 10.0
    tp = params()
    st = state(step_sign=1.0)
    nxt, j = drive(phase_freeze, Phase.FREEZE, st, tp, lambda j: 1.0, 5000)
    assert (nxt, j) == (Phase.GAIN_PRETEST, 1000)


@pytest.mark.parametrize("seed", [0, 1])
def test_freeze_estimates_white_noise(seed):
    sigma = 0.02
    e = white(1000, sigma, seed)
    tp = params(freeze_time=10.0)
    st = state(step_sign=1.0)
    nxt, _ = drive(phase_freeze, Phase.FREEZE, st, tp, lambda j: 5.0 + e[j - 1], 2000)
    assert nxt == Phase.GAIN_PRETEST
    assert st[0]["noise_std"] == pytest.approx(sigma, rel=0.08)
    assert st[0]["y0"] == pytest.approx(5.0, abs=4.0 * sigma / math.sqrt(1000))


def test_freeze_noise_estimate_is_blind_to_a_slow_drift():
    # a ramp of 0.05 pv/s: its std over the window is 0.14, its sample differences 5e-4
    tp = params(freeze_time=10.0)
    st = state(step_sign=1.0)
    drive(phase_freeze, Phase.FREEZE, st, tp, lambda j: 1.0 + 0.05 * j * H, 2000)
    assert st[0]["noise_std"] == pytest.approx(0.05 * H / math.sqrt(2.0), rel=1e-9)


def test_freeze_of_a_constant_pv_gives_no_noise():
    tp = params(freeze_time=1.0)
    st = state(step_sign=1.0)
    drive(phase_freeze, Phase.FREEZE, st, tp, lambda j: 0.7, 2000)
    assert st[0]["noise_std"] == 0.0


# --- gain_pretest -> dead_time -------------------------------------------------------------------


def _first_order_response(y0, K, step, theta, tau, noise=None, h=H):
    """pv after an input step ``step`` at t = 0: first order with dead time (t = j h)."""

    def pv(j):
        t = j * h
        e = noise[j] if noise is not None else 0.0
        if t <= theta:
            return y0 + e
        return y0 + K * step * (1.0 - math.exp(-(t - theta) / tau)) + e

    return pv


@pytest.mark.parametrize("K, step_sign", [(2.5, 1.0), (-1.5, 1.0), (0.8, -1.0), (-3.0, -1.0)])
def test_gain_pretest_waits_for_steady_state_then_gives_K(K, step_sign):
    y0, theta, tau = 1.0, 2.0, 4.0
    tp = params(steady_window=1.0, steady_tol=1e-4, pretest_timeout=3600.0,
                relay_hysteresis=0.004)
    st = state(y0=y0, step_sign=step_sign, plant_sign=1.0, relay_out=step_sign * B,
               hysteresis=0.004, record_scans=1000, step_scan=999)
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
    assert s["K_pretest"] == s["K"]
    assert s["plant_sign"] == math.copysign(1.0, K)
    assert s["relay_out"] == 0.0
    assert s["pretest_duration"] == pytest.approx(j * H, rel=1e-12)
    # it waited for the settling: at least a few time constants after the response
    assert j * H > theta + 5.0 * tau
    assert s["edge_y"] == pv(j)
    assert s["edge_final"] == pytest.approx(y0 + K * step_sign * B, rel=1e-9)
    assert s["edge_rate"] == pytest.approx(1.0 / tau, rel=1e-6)
    # the step's average residence time, the area above its response: theta + tau (to the
    # scan: the sum of the samples stands for the integral)
    assert s["step_tar"] == pytest.approx(theta + tau, abs=H)
    # pv is recorded on every scan; the falling edge follows the last one
    assert s["record_scans"] == 1000 + j
    assert s["edge_scan"] == 999 + j
    # noise-free: no filter, the relay hysteresis is the parameter
    assert s["filter_scans"] == 1
    assert s["hysteresis"] == 0.004


@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_gain_pretest_sets_the_filter_and_the_hysteresis(seed):
    y0, K, theta, tau, sigma = 1.0, 2.5, 2.0, 4.0, 1.1e-3
    tp = params(steady_window=1.0, relay_hysteresis=0.0)
    st = state(y0=y0, step_sign=1.0, plant_sign=1.0, relay_out=B, noise_std=sigma)
    pv = _first_order_response(y0, K, B, theta, tau, white(200_000, sigma, seed))
    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, 199_999)
    assert nxt == Phase.DEAD_TIME
    s = st[0]
    # the response counts once pv leaves y0 by 5 noise std: 5.5e-3 of 0.25 takes 0.09 s
    assert 201 < s["response_scans"] <= 201 + 12
    assert s["K"] == pytest.approx(K, rel=2e-3)
    assert s["K_pretest"] == s["K"]
    # moving average: (noise / (FILTER_TARGET |K B|))^2 samples (4 here), at most
    # FILTER_SHARE of the response delay (4.84 here)
    n = int(min((sigma / (FILTER_TARGET * abs(s["K"]) * B)) ** 2,
                FILTER_SHARE * s["response_scans"]))
    assert s["filter_scans"] == n == 4
    # relay hysteresis: 3 times the noise left on the averaged error
    assert s["hysteresis"] == pytest.approx(3.0 * sigma / math.sqrt(n), rel=1e-12)
    # with noise the edge value is the newest window mean, not the noisy last sample
    from autotuner.detectors import SS_M2

    assert s["edge_y"] == s["steady"][SS_M2]
    assert s["edge_final"] == pytest.approx(y0 + K * B, abs=3.0 * sigma)


def test_noisy_gain_pretest_filter_is_limited_by_the_response_delay():
    # much noise, early response: the filter may not average more than FILTER_SHARE of it
    y0, K, theta, tau, sigma = 0.0, 2.0, 0.4, 1.0, 0.004
    tp = params(steady_window=1.0)
    st = state(y0=y0, step_sign=1.0, plant_sign=1.0, relay_out=B, noise_std=sigma)
    pv = _first_order_response(y0, K, B, theta, tau, white(200_000, sigma, 5))
    nxt, _ = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, 199_999)
    assert nxt == Phase.DEAD_TIME
    s = st[0]
    assert (sigma / (FILTER_TARGET * abs(s["K"]) * B)) ** 2 > FILTER_SHARE * s["response_scans"]
    assert s["filter_scans"] == int(FILTER_SHARE * s["response_scans"])
    assert s["hysteresis"] == pytest.approx(3.0 * sigma / math.sqrt(s["filter_scans"]),
                                            rel=1e-12)


def test_gain_pretest_stays_while_not_steady():
    # a slow first-order settling (tau = 50 s) after a 2 s delay: not steady within the 200 s
    # fed, and well inside the time allowed
    tp = params(steady_window=1.0, pretest_timeout=3600.0)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    pv = _first_order_response(0.0, 1.0, B, 2.0, 50.0)
    nxt, _ = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, 20_000)
    assert nxt == Phase.GAIN_PRETEST
    # windows were evaluated (the window doubled while no slowing showed), none was steady
    assert st[0]["steady"][SS_SCALE] > 1.0 and st[0]["steady"][SS_COUNT] >= 3
    assert st[0]["relay_out"] == B


def test_gain_pretest_without_response_gives_no_response():
    tp = params(pretest_timeout=5.0)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, lambda j: 0.0, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_RESPONSE
    assert 500 <= j <= 502  # just after 5 s


def test_gain_pretest_that_never_settles_gives_no_steady_state():
    # responds after 2 s, then settles with tau = 50 s: beyond the pretest timeout of 30 s
    tp = params(pretest_timeout=30.0, steady_window=1.0)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    pv = _first_order_response(0.0, 1.0, B, 2.0, 50.0)
    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, 100_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_STEADY_STATE
    assert 30.0 <= j * H <= 30.0 + 2.0 * st[0]["response_scans"] * H  # next window after 30 s
    # the user's timeout ended it: the block recommends a longer one
    assert st[0]["recommended_pretest_timeout"] == UNSETTLED_TIMEOUT_FACTOR * 30.0


def test_gain_pretest_ramp_is_an_integrating_plant():
    # after a 2 s delay pv ramps without slowing down: an integrating process, recognised
    # when two doublings of the window (of the response delay, 2.01 s) show no slowing:
    # three windows each of 2.01, 4.02 and 8.04 s
    tp = params(steady_window=1.0, pretest_timeout=3600.0)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp,
                   lambda j: 0.0 if j <= 200 else 1e-3 * (j - 200), 100_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.PLANT_INTEGRATING
    assert j * H <= 2.0 + 3 * (2.01 + 4.02 + 8.04) + H


@pytest.mark.parametrize("den, window, timeout", [((3.308, 7.303, 3.115, 1.0), 0.211, 759.6),
                                                  ((0.5251, 1.2153, 1.68, 1.0), 0.1153, 415.2)])
def test_gain_pretest_of_an_underdamped_process_is_neither_unstable_nor_integrating(
        den, window, timeout):
    # underdamped pairs with a lag (underdamped-04 and -08 of the plant family in time units
    # of their scan): the onset of the first is a power of t and it overshoots, so its window
    # doublings do not square the ratio (not unstable); the second's rise keeps a ratio near
    # 0.92 over several doublings before it slows (not a ramp)
    dp = discretize(PlantSpec((1.0,), den, 0.05), H)
    ps = dp.new_state(0.0)
    ys = []
    for _ in range(40_000):
        ys.append(output(dp, ps))
        advance(dp, ps, B)
    tp = params(steady_window=window, pretest_timeout=timeout)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    nxt, _ = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, lambda j: ys[j], 39_000)
    assert nxt == Phase.DEAD_TIME, st[0]["error_id"]
    assert st[0]["K"] == pytest.approx(1.0, rel=1e-3)


@pytest.mark.parametrize("lag", [10.0, 30.0])
def test_gain_pretest_of_a_double_lag_without_dead_time_is_no_ramp(lag):
    # 1/(T s + 1)^2 with the default window of 1 s, short profile (whose window does not
    # double while the extrapolations may still follow): the response accelerates for T (10
    # and 30 windows) before its inflection; an accelerating onset is no ramp, however long
    # (it was taken for an integrating process once it had grown for 10 windows)
    dp = discretize(PlantSpec((1.0,), (lag * lag, 2.0 * lag, 1.0), 0.0), H)
    ps = dp.new_state(0.0)
    ys = []
    for _ in range(int(40.0 * lag / H)):
        ys.append(output(dp, ps))
        advance(dp, ps, B)
    tp = params(steady_window=1.0, pretest_timeout=3600.0, profile="short")
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    nxt, _ = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, lambda j: ys[j],
                   len(ys) - 1)
    assert nxt == Phase.DEAD_TIME, st[0]["error_id"]
    assert st[0]["K"] == pytest.approx(1.0, rel=1e-3)


def test_gain_pretest_exponential_growth_is_an_unstable_plant():
    tp = params(steady_window=1.0, pretest_timeout=3600.0)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    nxt, _ = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp,
                   lambda j: 0.0 if j <= 200 else math.expm1((j - 200) * H / 20.0), 100_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.PLANT_NOT_STABLE


@pytest.mark.parametrize("tau, h", [(200.0, 0.05), (1000.0, 0.2)])
def test_gain_pretest_of_a_lag_far_longer_than_the_window_settles(tau, h):
    # responds after 1 s with tau = 200 s or 1000 s: the window doubles until the response
    # is seen to slow down, then the pretest ends at the steady state (not a ramp). The
    # windows are in seconds, so a coarse scan (4,000 and 5,000 scans per tau) ends the
    # pretest as h = 0.01 s does: at 9.5 tau, the window grown 32 and 128 times
    tp = params(steady_window=1.0, pretest_timeout=20.0 * tau, sample_time=h)
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B)
    pv = _first_order_response(0.0, 1.0, B, 1.0, tau, h=h)
    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, int(20.0 * tau / h), h=h)
    assert nxt == Phase.DEAD_TIME, st[0]["error_id"]
    assert st[0]["K"] == pytest.approx(1.0, rel=1e-3)
    assert j * h < 15.0 * tau


def _noisy_pretest(tp, K, theta, tau, sigma, n, freeze, seeds, told=None, **fields):
    """The gain pretest of K e^(-theta s) / (tau s + 1) under white noise sigma, for n scans,
    after a freeze of ``freeze`` scans recorded as the block records them (noise seeds: the
    freeze's, the response's), the block told the noise ``told`` (sigma unless given).
    Returns (next phase, scans run, state)."""
    st = state(y0=0.0, step_sign=1.0, plant_sign=1.0, relay_out=B,
               noise_std=sigma if told is None else told, record_scans=freeze,
               step_scan=freeze - 1, **fields)
    for e in white(freeze, sigma, seeds[0]):
        record_sample(st[0]["record"], st[0]["record_info"], e)
    pv = _first_order_response(0.0, K, B, theta, tau, white(n + 1, sigma, seeds[1]))
    nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, tp, pv, n)
    return nxt, j, st


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_gain_pretest_of_a_lag_far_longer_than_the_window_waits_for_its_tail(seed):
    # tau 40 s behind 0.5 s, windows of 1 s, noise 1 % of K B: each window moves by less
    # than the noise long before the step is done (the window detector alone ended at 2.4
    # tau, 9 % short). The response's last half must show no change beyond the noise of its
    # spans' means, so the gain is within a few of its standard errors, which it reports
    from autotuner.phases import PRETEST_UNSETTLED

    K, theta, tau, sigma = 2.0, 0.5, 40.0, 0.01 * 2.0 * B
    tp = params(steady_window=1.0, pretest_timeout=3600.0)
    nxt, j, st = _noisy_pretest(tp, K, theta, tau, sigma, int(20.0 * tau / H), 1000,
                                (seed + 100, seed))
    assert nxt == Phase.DEAD_TIME, st[0]["error_id"]
    s = st[0]
    assert s["pretest_predicted"] != PRETEST_UNSETTLED
    assert not s["warnings"] & WarningBit.PRETEST_UNSETTLED
    assert 0.0 < s["K_pretest_se"] < 1e-3 * K
    assert abs(s["K"] - K) <= 4.0 * s["K_pretest_se"]
    assert j * H > 5.0 * tau
    # the step's average residence time: the noise's sum over 20 tau is a few scans of it
    assert s["step_tar"] == pytest.approx(theta + tau, rel=0.01)


def test_noisy_gain_pretest_of_a_dead_time_dominant_process_has_the_noise_it_reports():
    # theta 5 s, tau 0.2 s (the window is the response delay, 500 scans, longer than the
    # tail's spans): the final value is the last window's mean. The detector's final value
    # added the last change of two window means, five times the noise variance of one mean,
    # and the gain's errors were twice the standard error it reported
    K, theta, tau, sigma = 2.0, 5.0, 0.2, 0.01 * 2.0 * B
    tp = params(steady_window=1.0, pretest_timeout=3600.0)
    z = []
    for seed in range(40):
        nxt, _, st = _noisy_pretest(tp, K, theta, tau, sigma, int(40.0 * theta / H), 1000,
                                    (seed + 500, seed + 600))
        assert nxt == Phase.DEAD_TIME, st[0]["error_id"]
        z.append((st[0]["K"] - K) / st[0]["K_pretest_se"])
    # (y0 is given exactly, so the errors are at most the final value's share of the standard
    # error: 0.82 of it; the detector's extrapolated final value gave 1.33)
    assert 0.4 < np.std(z) < 1.0 and abs(np.mean(z)) < 0.4


def test_noisy_pretest_reports_the_gains_error_with_the_noise_of_its_settled_tail():
    # a freeze of 60 scans told the noise 30 % low (its estimate is good to about a tenth):
    # the standard error comes from the noise pooled with the settled tail's many scans, so
    # it is the one of the true noise, not 30 % low
    K, theta, tau, sigma = 2.0, 5.0, 0.2, 0.01 * 2.0 * B
    tp = params(steady_window=1.0, pretest_timeout=3600.0)
    se = {}
    for told in (sigma, 0.7 * sigma):
        nxt, _, st = _noisy_pretest(tp, K, theta, tau, sigma, int(40.0 * theta / H), 60,
                                    (500, 600), told)
        assert nxt == Phase.DEAD_TIME, st[0]["error_id"]
        se[told] = st[0]["K_pretest_se"]
        assert st[0]["noise_std"] == told  # the thresholds keep the freeze's estimate
    assert se[0.7 * sigma] == pytest.approx(se[sigma], rel=0.05)


@pytest.mark.parametrize("blocks", [RECORD_BLOCKS // 2, 3 * RECORD_BLOCKS + 5])
def test_record_tail_noise_is_the_noise_of_the_tail_whatever_the_block_length(blocks):
    buf, info = np.zeros(RECORD_BLOCKS), np.zeros(REC_SLOTS)
    record_reset(info)
    rng = np.random.default_rng(4)
    half = blocks // 2
    sigma = np.where(np.arange(blocks) < half, 1.0, 0.1)  # the tail is the quieter half
    for k, e in enumerate(sigma * rng.standard_normal(blocks)):
        record_sample(buf, info, 5.0 + 1e-4 * k + e)  # on a slow ramp
    var, m = record_tail_noise(buf, info, half)
    assert var == pytest.approx(0.01, rel=0.1)
    assert m >= TAIL_NOISE_MIN
    few = blocks - TAIL_NOISE_MIN * info[REC_DECIM]  # fewer differences than TAIL_NOISE_MIN
    var, m = record_tail_noise(buf, info, few)
    assert math.isnan(var) and m == 0.0


@pytest.mark.parametrize("theta, tau, window, timeout, recommended", [
    # the lag of the test above, whose tail is flat at 520 s: pretest_timeout ends it at 250 s
    (0.5, 40.0, 1.0, 250.0, 500.0),
    # the response's own limit ends it (docs/method.md 2.2): no pretest_timeout to raise
    (0.05, 100.0, 0.5, 36000.0, math.nan),
])
def test_noisy_pretest_that_times_out_before_its_tail_settles_goes_on_and_warns(
        theta, tau, window, timeout, recommended):
    # the window detector is steady, the response's last half is not yet flat beyond the
    # noise: the pretest ends unsettled, the record fit will give the gain (2.8), and the
    # warning says the gain is less certain than its standard error
    from autotuner.phases import PRETEST_UNSETTLED

    K, sigma = 2.0, 0.01 * 2.0 * B
    tp = params(steady_window=window, pretest_timeout=timeout)
    nxt, j, st = _noisy_pretest(tp, K, theta, tau, sigma, int(20.0 * tau / H), 1000, (100, 0),
                                recommended_pretest_timeout=math.nan)
    assert nxt == Phase.DEAD_TIME, st[0]["error_id"]
    s = st[0]
    assert s["pretest_predicted"] == PRETEST_UNSETTLED
    assert s["warnings"] & WarningBit.PRETEST_UNSETTLED
    assert j * H < min(timeout, 10.0 * tau) + 2 * H
    if math.isnan(recommended):
        assert math.isnan(s["recommended_pretest_timeout"])
    else:
        assert j * H == pytest.approx(timeout, abs=2 * H)
        assert s["recommended_pretest_timeout"] == recommended


# --- dead_time -> relay1 ----------------------------------------------------------------------


def _dead_time_state(**kw):
    fields = dict(
        y0=1.0, K=2.0, K_pretest=2.0, step_sign=1.0, plant_sign=1.0, edge_y=1.2,
        edge_final=1.2, edge_rate=0.0, pretest_duration=50.0, relay_out=0.0,
    )
    fields.update(kw)
    st = state(**fields)
    st[0]["lc"][:] = 9.0  # garbage the transition must reset
    st[0]["cycle"][:] = 9.0
    return st


def _drive_dead_time(st, tp, pv, max_scans=20_000):
    """Drive the dead-time phase; (next phase, j that left, j of the detection, dead time)."""
    seen = {}

    def each(j, st, pv_j):
        assert st[0]["relay_out"] == 0.0  # the output stays at u0 the whole phase
        if st[0]["error_id"] == ErrorId.NONE:
            assert st[0]["record_scans"] == j  # pv is recorded on every scan
        if "j" not in seen and not math.isnan(st[0]["dead_time"]):
            seen["j"] = j
            seen["dead_time"] = float(st[0]["dead_time"])
            assert st[0]["hold_scans"] == 2 * j

    nxt, j = drive(phase_dead_time, Phase.DEAD_TIME, st, tp, pv, max_scans, each)
    return nxt, j, seen.get("j"), seen.get("dead_time")


@pytest.mark.parametrize("k_first", [301, 42, 1])
def test_dead_time_at_the_first_sample_beyond_the_threshold(k_first):
    tp = params(dead_time_threshold=1e-7, dead_time_timeout=0.0)
    st = _dead_time_state()

    def pv(j):
        if j < k_first:
            return 1.2 + (1e-9 if j % 2 else -1e-9)  # below the threshold 1e-7 * |K B|
        return 1.2 - 0.2 * (1.0 - math.exp(-(j - k_first + 1) * H / 4.0))

    nxt, j, j_detect, dead_time = _drive_dead_time(st, tp, pv)
    assert j_detect == k_first
    assert dead_time == pytest.approx((k_first - 1) * H, abs=1e-12)
    # the output is held at u0 until twice the detection scan (pv recorded for the fit)
    assert nxt == Phase.RELAY1
    assert j == 2 * k_first
    assert st[0]["dead_time"] == dead_time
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

    nxt, j, j_detect, dead_time = _drive_dead_time(st, tp, pv)
    assert j_detect == 200 and dead_time == pytest.approx(1.99, abs=1e-12)
    assert (nxt, j) == (Phase.RELAY1, 400)


def test_dead_time_reverse_acting_plant():
    # K < 0: pv was below y0 in the pretest and rises back after the falling edge
    tp = params()
    st = _dead_time_state(K=-2.0, K_pretest=-2.0, plant_sign=-1.0, edge_y=0.8, edge_final=0.8)

    def pv(j):
        return 0.8 if j < 151 else 0.8 + 1e-4 * (j - 150)

    nxt, j, j_detect, dead_time = _drive_dead_time(st, tp, pv)
    assert j_detect == 151
    assert dead_time == pytest.approx(1.5, abs=1e-12)
    assert (nxt, j) == (Phase.RELAY1, 302)


def test_dead_time_follows_the_settling_still_going_on_at_the_edge():
    # pv was still approaching 1.2 at rate 0.5/s when the relay fell: that continuation is
    # not a response; the response starts at sample 251
    tp = params()
    st = _dead_time_state(edge_y=1.19, edge_final=1.2, edge_rate=0.5)

    def trend(j):
        return 1.2 - 0.01 * math.exp(-0.5 * j * H)

    def pv(j):
        return trend(j) if j < 251 else trend(j) - 1e-3 * (j - 250)

    nxt, j, j_detect, dead_time = _drive_dead_time(st, tp, pv)
    assert j_detect == 251
    assert dead_time == pytest.approx(2.5, abs=1e-12)
    assert (nxt, j) == (Phase.RELAY1, 502)


def test_dead_time_on_the_averaged_pv_waits_for_a_full_filter_and_removes_its_delay():
    # filter of 9 samples (delay 4 scans), noise 1e-4: threshold 4e-4/3. pv steps by -0.01 from
    # scan 1; the averaged pv is beyond the threshold at once, but the detector waits for a
    # full filter (scan 9) and takes its delay off: (9 - 1) h - 4 h
    tp = params()
    st = _dead_time_state(noise_std=1e-4, filter_scans=9)
    nxt, j, j_detect, dead_time = _drive_dead_time(st, tp, lambda j: 1.19)
    assert j_detect == 9
    assert dead_time == pytest.approx(4 * H, abs=1e-12)
    assert (nxt, j) == (Phase.RELAY1, 18)


def test_dead_time_on_the_averaged_pv_of_a_ramp_response():
    # the response is a ramp from scan 301 on; the moving average of 9 lags by 4 scans
    tp = params(dead_time_threshold=1e-7)
    st = _dead_time_state(noise_std=1e-5, filter_scans=9)
    threshold = 4.0 * 1e-5 / 3.0

    def pv(j):
        return 1.2 if j < 301 else 1.2 - 1e-4 * (j - 300)

    nxt, j, j_detect, dead_time = _drive_dead_time(st, tp, pv)
    # the average of the 9 newest samples first exceeds the threshold
    k = next(k for k in range(301, 400) if np.mean([1.2 - pv(i) for i in range(k - 8, k + 1)])
             > threshold)
    assert j_detect == k
    assert dead_time == pytest.approx((k - 1) * H - 4 * H, abs=1e-12)
    assert (nxt, j) == (Phase.RELAY1, 2 * k)


@pytest.mark.parametrize("timeout, pretest, t_limit", [(0.0, 5.0, 5.0), (2.0, 50.0, 2.0)])
def test_dead_time_timeout_gives_no_response(timeout, pretest, t_limit):
    tp = params(dead_time_timeout=timeout)
    st = _dead_time_state(pretest_duration=pretest)
    nxt, j = drive(phase_dead_time, Phase.DEAD_TIME, st, tp, lambda j: 1.2, 100_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_RESPONSE
    assert math.isnan(st[0]["dead_time"])
    assert t_limit <= j * H <= t_limit + 2.5 * H


def test_dead_time_found_within_the_timeout_is_not_a_no_response():
    # the response at 1.5 s is inside the 2 s timeout, the hold after it (to 3.02 s) is not
    tp = params(dead_time_timeout=2.0)
    st = _dead_time_state()
    nxt, j, j_detect, dead_time = _drive_dead_time(
        st, tp, lambda j: 1.2 if j < 151 else 1.2 - 1e-4 * (j - 150)
    )
    assert j_detect == 151 and dead_time == pytest.approx(1.5, abs=1e-12)
    assert st[0]["error_id"] == ErrorId.NONE
    assert (nxt, j) == (Phase.RELAY1, 302)


def _pretest_and_dead_time(noise, theta=2.0, tau=4.0, K=2.5, y0=1.0):
    """freeze -> gain_pretest -> dead_time on a first-order plant with dead time, pv = the
    plant + noise[k]; returns the state after the dead-time phase left (or failed)."""
    tp = params(freeze_time=2.0, steady_window=1.0)
    st = state(step_sign=1.0, plant_sign=1.0)
    k = [0]  # scans since the start of the freeze
    t_step = [None]
    t_edge = [None]

    def pv(_j):
        t = k[0] * H
        y = y0
        if t_step[0] is not None and t - t_step[0] > theta:
            y += K * B * (1.0 - math.exp(-(t - t_step[0] - theta) / tau))
        if t_edge[0] is not None and t - t_edge[0] > theta:
            y -= K * B * (1.0 - math.exp(-(t - t_edge[0] - theta) / tau))
        return y + noise[k[0]]

    phase = Phase.FREEZE
    fns = {Phase.FREEZE: phase_freeze, Phase.GAIN_PRETEST: phase_gain_pretest,
           Phase.DEAD_TIME: phase_dead_time}
    while phase in fns:
        k[0] += 1
        nxt = scan(fns[phase], st, tp, pv(0))
        if nxt != phase:
            st[0]["phase_scans"] = 0
            if nxt == Phase.GAIN_PRETEST:
                t_step[0] = k[0] * H  # the relay steps after this scan
            elif nxt == Phase.DEAD_TIME:
                t_edge[0] = k[0] * H
        phase = nxt
    return phase, st


@pytest.mark.parametrize(
    "name, noise",
    [
        ("noise-free", np.zeros(200_000)),
        # a simulated noise-free plant whose output wobbles by one ulp (rounding)
        ("rounding", np.where(np.arange(200_000) % 2 == 0, 0.0, 2.220446049250313e-16)),
        ("tiny noise", white(200_000, 1e-6, 4)),
        ("noise", white(200_000, 1e-3, 4)),
    ],
)
def test_pretest_and_dead_time_of_a_first_order_plant(name, noise):
    # pv is still settling at the falling edge (up to steady_tol of the step, 2.5e-5 here)
    phase, st = _pretest_and_dead_time(noise)
    s = st[0]
    assert phase == Phase.RELAY1
    assert s["K"] == pytest.approx(2.5, rel=3e-3)
    # the threshold detector is late by what the noise hides (0.08 s for noise 1e-3)
    assert 2.0 - 1.5 * H <= s["dead_time"] <= 2.0 + 0.15


# --- cycle phases with a synthetic sine ------------------------------------------------------

Y0 = 1.0
PERIOD = 2.37  # 237 samples
W = 2.0 * math.pi / PERIOD
AMP = 0.05


def _cycle_state(**kw):
    fields = dict(y0=Y0, K=2.0, K_pretest=2.0, plant_sign=1.0, step_sign=1.0,
                  pretest_duration=100.0, period1_relay=PERIOD, period2_relay=PERIOD)
    fields.update(kw)
    return state(**fields)


def _sine_pv(amplitude=AMP, growth=0.0, harmonic3=0.0, noise=None):
    """pv whose error signal plant_sign*(y0 - pv) is amplitude*e^{growth t} sin(w t) (plus a
    third harmonic and noise when given)."""

    def pv(j):
        t = j * H
        e = math.sin(W * t) + harmonic3 * math.sin(3.0 * W * t)
        return Y0 - amplitude * math.exp(growth * t) * e - (noise[j] if noise is not None else 0.0)

    return pv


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
    assert s["error_id"] == ErrorId.NONE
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


def test_relay1_amplitude_is_the_first_harmonic_of_the_error():
    # error AMP (sin wt + 0.3 sin 3wt): half its peak-to-peak is 0.92 AMP, its first harmonic
    # AMP; the describing function 4B/(pi A) takes the first harmonic
    tp = params()
    st = _cycle_state()
    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp, _sine_pv(harmonic3=0.3), 50_000)
    assert nxt == Phase.SAT_RELAY1
    assert st[0]["amplitude1"] == pytest.approx(AMP, rel=1e-4)
    assert st[0]["Ku1"] == pytest.approx(4.0 * B / (math.pi * AMP), rel=1e-4)
    assert st[0]["period1_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)


def test_relay1_reverse_acting_plant_uses_the_sign_in_the_error():
    tp = params()
    st = _cycle_state(K=-2.0, K_pretest=-2.0, plant_sign=-1.0)
    # error = -(y0 - pv) = AMP sin(wt)
    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp,
                   lambda j: Y0 + AMP * math.sin(W * j * H), 50_000)
    assert nxt == Phase.SAT_RELAY1
    assert st[0]["amplitude1"] == pytest.approx(AMP, rel=1e-4)


def test_relay1_uses_the_hysteresis_of_the_state():
    # the hysteresis in use is st.hysteresis (the pretest may have raised it for noise), not
    # the parameter
    tp = params(relay_hysteresis=0.0)
    st = _cycle_state(hysteresis=0.02)
    previous = [0.0]

    def each(j, st, pv_j):
        s = Y0 - pv_j
        out = st[0]["relay_out"]
        if st[0]["phase_scans"] == j and st[0]["Ku1"] == 0.0:
            if abs(s) <= 0.02 and previous[0] != 0.0:
                assert out == previous[0]  # held inside the band
            elif abs(s) > 0.02:
                assert out == math.copysign(B, s)
        previous[0] = out

    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp, _sine_pv(), 50_000, each)
    assert nxt == Phase.SAT_RELAY1
    assert st[0]["period1_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)
    assert st[0]["amplitude1"] == pytest.approx(AMP, rel=1e-4)


def _check_relay_on_the_moving_average(n, hysteresis):
    """each() hook: the relay output is the ideal relay on the moving average of the error."""
    ma = np.zeros(MA_SLOTS)
    moving_average_reset(ma)
    ring = np.zeros(MA_MAX)
    previous = [0.0]

    def each(j, st, pv_j):
        s_f = moving_average(ma, ring, Y0 - pv_j, n)
        if st[0]["phase_scans"] == j:
            assert st[0]["relay_out"] == ideal_relay(s_f, previous[0], B, hysteresis)
        previous[0] = st[0]["relay_out"]

    return each


def test_relay1_acts_on_the_moving_average_and_corrects_the_limit_cycle_delay():
    # a filter of 9 samples (delay 4 h): the relay switches 4 h after the error's crossing and
    # the averaged pv reverses 4 h after pv, so the measured delay loses 4 h: P/4 - 4 h here
    # (the synthetic pv does not follow the relay). The amplitude is that of the raw error.
    n = 9
    tp = params()
    st = _cycle_state(filter_scans=n)
    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp, _sine_pv(), 50_000,
                   _check_relay_on_the_moving_average(n, 0.0))
    assert nxt == Phase.SAT_RELAY1
    s = st[0]
    assert s["amplitude1"] == pytest.approx(AMP, rel=1e-4)
    assert s["period1_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)
    assert s["limit_cycle_delay"] == pytest.approx(PERIOD / 4.0 - 4 * H, abs=2.0 * H)


@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_relay1_converges_on_the_averaged_error(seed):
    sigma, n = 2e-3, 16
    hysteresis = 3.0 * sigma / math.sqrt(n)
    tp = params()
    st = _cycle_state(noise_std=sigma, filter_scans=n, hysteresis=hysteresis)
    pv = _sine_pv(noise=white(60_000, sigma, seed))
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, pv, 50_000,
                   _check_relay_on_the_moving_average(n, hysteresis))
    assert nxt == Phase.SAT_RELAY1
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    assert s["cycle"][CY_N] == 0.0  # reset for the next phase
    assert s["period1_relay"] == pytest.approx(PERIOD, rel=3e-3)
    assert s["amplitude1"] == pytest.approx(AMP, rel=0.01)
    assert s["Ku1"] == pytest.approx(4.0 * B / (math.pi * s["amplitude1"]), rel=1e-14)
    # 2 NOISY_HALF cycles are averaged (more than noise-free), but not the whole budget
    assert 2 * NOISY_HALF * PERIOD < j * H < 20.0 * PERIOD


def _short_sine(scans, growth=0.0):
    """pv whose error is a sine of ``scans`` scans per period (amplitude growing at growth)."""
    w = 2.0 * math.pi / (scans * H)
    return lambda j: Y0 - AMP * math.exp(growth * j * H) * math.sin(w * j * H + 0.3)


@pytest.mark.parametrize("scans, dead_time, fault", [
    (16, 0.3, ErrorId.SAMPLE_TIME_TOO_COARSE),  # 16 scans per period: too few
    (40, 0.05, ErrorId.SAMPLE_TIME_TOO_COARSE),  # a dead time of 5 scans: too few
    (40, 0.3, ErrorId.NOT_CONVERGING),  # enough scans: the cycle just does not settle
])
def test_relay1_that_does_not_settle_names_a_coarse_sample_time(scans, dead_time, fault):
    tp = params(max_cycles=8)
    st = _cycle_state(dead_time=dead_time, period1_relay=math.nan)  # relay1: not measured yet
    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp, _short_sine(scans, growth=0.5), 10_000)
    s = st[0]
    assert nxt == Phase.IDLE and s["error_id"] == fault
    if fault == ErrorId.SAMPLE_TIME_TOO_COARSE:  # 20 scans per period, 10 per dead time
        assert s["recommended_sample_time"] == pytest.approx(
            min(scans * H / 20.0, dead_time / 10.0), rel=1e-6)


def test_relay1_biased_by_the_sampling_names_a_coarse_sample_time():
    # 7 scans per period: 4 on one side, 3 on the other, a mean relay output of B/7 that the
    # bias test takes for a load step (it used to end in load_disturbance)
    tp = params()
    st = _cycle_state(dead_time=0.3, period1_relay=math.nan)
    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp, _short_sine(7), 10_000)
    s = st[0]
    assert nxt == Phase.IDLE
    assert s["disturbance_retries"] == tp[0]["max_disturbance_retries"]
    assert s["error_id"] == ErrorId.SAMPLE_TIME_TOO_COARSE
    assert s["recommended_sample_time"] == pytest.approx(7 * H / 20.0, rel=1e-6)


def test_sat_relay1_whose_oscillation_stops_names_a_coarse_sample_time():
    # the timer saw pv move within the first scan (dead time 0): below one scan
    tp = params()
    st = _cycle_state(dead_time=0.0, slope1=2.0 / AMP)
    pv = _short_sine(100)
    nxt, _ = drive(phase_sat_relay1, Phase.SAT_RELAY1, st, tp,
                   lambda j: pv(j) if j < 250 else Y0 - 0.01, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.SAMPLE_TIME_TOO_COARSE
    assert st[0]["recommended_sample_time"] == pytest.approx(H / 10.0, rel=1e-9)


@pytest.mark.parametrize("dead_time", [0.1, 2.0])
def test_relay1_counts_the_oscillation_stopped_after_three_periods_of_twice_the_dead_time(
        dead_time):
    """Crossings under a second apart, then none: the oscillation has stopped once three of its
    periods pass without an upward crossing, or three times twice the dead time when that
    is longer (a relay loop's half period is at least the dead time: crossings closer than
    that are a transient left from the phase before, and a limit cycle is still to come)."""
    tp = params()
    st = _cycle_state(dead_time=dead_time, pretest_duration=1e6)
    pv = _short_sine(100)
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp,
                   lambda j: pv(j) if j < 250 else Y0 - 0.01, 10_000)
    s = st[0]
    assert nxt == Phase.IDLE and s["error_id"] == ErrorId.NO_OSCILLATION
    assert s["cycle"][CY_N] >= 1.0 and s["cycle"][CY_P_LAST] < 1.0
    quiet = 3.0 * max(s["cycle"][CY_P_LAST], 2.0 * dead_time)
    assert j * H - s["cycle"][CY_T_UP] == pytest.approx(quiet, abs=2 * H)


def test_relay1_without_oscillation_times_out_with_no_oscillation():
    tp = params(cycle_timeout_factor=10.0)
    st = _cycle_state(pretest_duration=1.0)
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, lambda j: Y0 - 0.01, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION
    assert 1000 <= j <= 1002  # just after 10 * pretest_duration


def test_relay1_growing_oscillation_exceeds_the_cycle_budget():
    # it oscillates but never settles: not converging (not "no oscillation")
    tp = params(min_cycles=4, max_cycles=8)
    st = _cycle_state(pretest_duration=1e6)
    growth = math.log(1.1) / PERIOD
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, _sine_pv(growth=growth), 50_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NOT_CONVERGING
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
    # the budget is 1.5 (max_cycles + 2) relay periods: 1.5 * 42 * 0.1 s
    tp = params()
    st = _cycle_state(slope1=30.0, period1_relay=0.1)
    nxt, j = drive(phase_sat_relay1, Phase.SAT_RELAY1, st, tp, lambda j: Y0, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION
    assert 630 <= j <= 632


def _integral_sine_pv(amplitude=AMP):
    """pv whose integrated error sum(e h) is about amplitude*sin(w t): e = amplitude*w*cos."""
    return lambda j: Y0 - amplitude * W * math.cos(W * j * H)


def test_relay2_on_the_integrated_error_converges_to_sat_relay2_with_Ku2():
    tp = params(relay_hysteresis=0.05)  # the integrated loop uses no hysteresis
    st = _cycle_state(integrator=0.0, hysteresis=0.05)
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


@pytest.mark.parametrize("pretest_duration, budget_scans", [(1.0, 3780), (5.0, 5000)])
def test_relay2_budget_exceeded_gives_no_oscillation(pretest_duration, budget_scans):
    # budget: 1.5 (max_cycles + 2) times 6 first-relay periods = 1.5 * 42 * 6 * 0.1 s, or
    # cycle_timeout_factor (10) pretest durations when longer (a lag-dominant process)
    tp = params()
    st = _cycle_state(period1_relay=0.1, pretest_duration=pretest_duration)
    nxt, j = drive(phase_relay2, Phase.RELAY2, st, tp, lambda j: Y0 - 1e-3, 10_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NO_OSCILLATION
    assert budget_scans <= j <= budget_scans + 2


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


def test_sat_relay2_budget_exceeded_gives_not_converging():
    tp = params(min_cycles=3, max_cycles=5)
    st = _cycle_state(slope2=3.0, pretest_duration=1e6)
    growth = math.log(1.2) / PERIOD
    nxt, _ = drive(phase_sat_relay2, Phase.SAT_RELAY2, st, tp,
                   lambda j: Y0 - AMP * W * math.exp(growth * j * H) * math.cos(W * j * H),
                   50_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.NOT_CONVERGING
    assert st[0]["cycle"][CY_N] == 5


# --- the cycle phases in a closed loop with plant 1 ---------------------------------------------

_P1_LOOP = {}


def p1_closed_loop():
    """relay1 -> sat_relay1 -> relay2 -> sat_relay2 -> compute on the exact discrete plant 1;
    (phases seen, final state). Run once."""
    if not _P1_LOOP:
        dp = discretize(PlantSpec.from_factored(P1_K, (P1_T1, P1_T2), delay=P1_THETA), H)
        u0 = 0.5
        ps = dp.new_state(u0)
        tp = params(relay_hysteresis=0.0)
        y0 = P1_K * u0
        st = _cycle_state(y0=y0, K=P1_K, K_pretest=P1_K, pretest_duration=200.0,
                          dead_time=P1_THETA)
        st[0]["phase"] = Phase.RELAY1
        seen = [Phase.RELAY1]
        for _ in range(200_000):
            y = output(dp, ps)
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
            advance(dp, ps, u0 + st[0]["relay_out"])
        _P1_LOOP.update(seen=seen, state=st)
    return _P1_LOOP["seen"], _P1_LOOP["state"]


def test_cycle_phases_in_closed_loop_with_plant_1_measure_w1_and_w2():
    seen, st = p1_closed_loop()
    assert seen == [Phase.RELAY1, Phase.SAT_RELAY1, Phase.RELAY2, Phase.SAT_RELAY2,
                    Phase.COMPUTE]
    s = st[0]
    # docs/method.md 9.2: the saturation relay leaves w1 about 0.11 %, w2 about 0.14 % low
    assert s["omega1"] == pytest.approx(P1_W1, rel=3e-3)
    assert s["omega2"] == pytest.approx(P1_W2, rel=6e-3)
    # the ideal relay's describing function is biased, but only by some per cent
    assert s["Ku1"] == pytest.approx(P1_KU, rel=0.1)
    assert s["Ku2"] == pytest.approx(P1_KU2, rel=0.1)
    # the limit-cycle delay of an SOPDT plant is longer than its dead time
    assert s["limit_cycle_delay"] > P1_THETA


# --- compute -> refine / tune -------------------------------------------------------------------


def _compute_state(**kw):
    fields = dict(K=P1_K, K_pretest=P1_K, Ku1=P1_KU, omega1=P1_W1, omega2=P1_W2,
                  dead_time=P1_THETA)
    fields.update(kw)
    return state(**fields)


@pytest.mark.parametrize(
    "refine, record_fit, expected",
    [(True, True, Phase.REFINE), (False, False, Phase.TUNE), (False, True, Phase.FIT)],
)
def test_compute_closed_form_then_refine_or_tune(refine, record_fit, expected):
    tp = params(refine=refine, record_fit=record_fit)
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
    assert s["K"] == P1_K  # noise-free: the pretest's gain
    Tm, theta_c = critically_damped(P1_K, P1_KU, P1_W1)
    assert (s["Tm"], s["theta_c"]) == pytest.approx((Tm, theta_c), rel=1e-14)
    assert 0.0 < s["theta_c"] < P1_THETA
    assert s["omega1_eff"] == P1_W1 and s["omega2_eff"] == P1_W2
    assert s["refine_iter"] == 0 and s["refined"] == 0


def test_compute_reverse_acting_plant_uses_abs_K_for_the_critical_model():
    tp = params()
    st = _compute_state(K=-P1_K, K_pretest=-P1_K)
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
    ],
)
def test_compute_inconsistent_measurements(dead_time, omega1, omega2):
    tp = params(record_fit=False)
    st = _compute_state(dead_time=dead_time, omega1=omega1, omega2=omega2)
    assert scan(phase_compute, st, tp, 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT
    # with the record fit, no closed form is not an error: the fit finds the model
    st = _compute_state(dead_time=dead_time, omega1=omega1, omega2=omega2)
    assert scan(phase_compute, st, params(), 0.0) == Phase.FIT
    assert st[0]["error_id"] == ErrorId.NONE and st[0]["form"] == ModelForm.NONE


def test_compute_with_a_dead_time_below_one_scan_names_the_sample_time():
    # the timer saw pv move within the first scan (dead time 0): not inconsistent
    # measurements but a sample time too coarse for the dead time (h / 10 at most)
    st = _compute_state(dead_time=0.0, period1_relay=16.0)
    assert scan(phase_compute, st, params(record_fit=False), 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.SAMPLE_TIME_TOO_COARSE
    assert st[0]["recommended_sample_time"] == pytest.approx(H / 10.0, rel=1e-12)
    # with the record fit the test goes on: the fit finds the model
    st = _compute_state(dead_time=0.0, period1_relay=16.0)
    assert scan(phase_compute, st, params(), 0.0) == Phase.FIT
    assert st[0]["error_id"] == ErrorId.NONE


def unit_step(tau, a, b):
    """Closed-form unit step response of 1/(a s^2 + b s + 1) at tau [s] (0 for tau <= 0),
    any damping: builds the records the fit is tested on."""
    if tau <= 0.0:
        return 0.0
    disc = b * b - 4.0 * a
    if disc > 1e-12 * b * b:
        r = math.sqrt(disc)
        t1 = 0.5 * (b + r)
        t2 = a / t1
        return 1.0 - (t1 * math.exp(-tau / t1) - t2 * math.exp(-tau / t2)) / (t1 - t2)
    if disc < -1e-12 * b * b:
        T = math.sqrt(a)
        xi = b / (2.0 * T)
        wd = math.sqrt(1.0 - xi * xi) / T
        return 1.0 - math.exp(-xi * tau / T) * (
            math.cos(wd * tau) + xi / math.sqrt(1.0 - xi * xi) * math.sin(wd * tau)
        )
    T = 0.5 * b
    return 1.0 - (1.0 + tau / T) * math.exp(-tau / T)



def _sopdt_record(st, K, theta, a, b, y0, h, step_scan, edge_scan, n, noise=None):
    """Fill the state's pv record with the pretest of K e^{-theta s}/(a s^2 + b s + 1): relay
    +B after record scan step_scan, back to 0 after edge_scan; n scans, plus noise."""
    s = st[0]
    record_reset(s["record_info"])
    G = K * B
    for k in range(n):
        pv = y0 + G * (unit_step((k - step_scan) * h - theta, a, b)
                       - unit_step((k - edge_scan) * h - theta, a, b))
        record_sample(s["record"], s["record_info"], pv + (noise[k] if noise is not None else 0.0))
    s["record_scans"] = n
    s["step_scan"] = step_scan
    s["edge_scan"] = edge_scan


@pytest.mark.parametrize("unsettled", [True, False])
def test_noisy_compute_fits_the_dead_time_and_the_gain_to_the_record(unsettled):
    # with noise the threshold dead time (3.2 s here) is late; theta and K are fitted to the
    # recorded pretest instead (a, b from the closed form with the measured frequencies). The
    # fitted gain replaces the pretest's only after a pretest that timed out unsettled: a
    # settled one's averaged tail is the finer gain
    from autotuner.phases import PRETEST_UNSETTLED

    st = _compute_state(dead_time=3.2, K=2.04, K_pretest=2.04, noise_std=1e-3, step_sign=1.0,
                        plant_sign=1.0, pretest_predicted=PRETEST_UNSETTLED if unsettled else 0)
    _sopdt_record(st, P1_K, P1_THETA, P1_T1 * P1_T2, P1_T1 + P1_T2, 0.0, H, 999, 3999, 4000 + 640)
    tp = params()
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    assert s["theta_source"] == THETA_STEP_FIT
    assert s["theta"] == pytest.approx(P1_THETA, abs=1e-5)
    assert s["rtheta"] == s["theta"]
    assert s["K"] == (pytest.approx(P1_K, rel=1e-5) if unsettled else 2.04)
    assert s["K_pretest"] == 2.04 and s["dead_time"] == 3.2  # the pretest's measurements stay
    assert s["a"] == pytest.approx(P1_T1 * P1_T2, rel=1e-4)
    assert s["b"] == pytest.approx(P1_T1 + P1_T2, rel=1e-4)
    assert s["form"] == ModelForm.OVERDAMPED


def test_noisy_compute_without_a_usable_record_is_inconsistent():
    st = _compute_state(noise_std=1e-3, step_sign=1.0, plant_sign=1.0)
    _sopdt_record(st, P1_K, P1_THETA, 20.0, 12.0, 0.0, H, 2, 8, 10)  # 10 samples: too short
    assert scan(phase_compute, st, params(record_fit=False), 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT


# --- step_fit: the record and the fit of the pretest ------------------------------------------


def _reference_step(tau, a, b):
    """Unit step response of 1/(a s^2 + b s + 1) from the matrix exponential."""
    A = np.array([[0.0, 1.0], [-1.0 / a, -b / a]])
    Bv = np.array([0.0, 1.0 / a])
    x = np.linalg.solve(A, (expm(A * tau) - np.eye(2)) @ Bv)
    return x[0]


@pytest.mark.parametrize(
    "a, b",
    [
        (20.0, 12.0),  # overdamped, T1 = 10, T2 = 2
        (9.0, 6.0),  # critically damped, T = 3
        (4.0, 1.0),  # underdamped, xi = 0.25
        (1.0, 2.0 + 1e-14),  # critical within rounding
    ],
)
def test_unit_step_matches_the_analytic_sopdt_step(a, b):
    for tau in (1e-3, 0.3, 1.0, 2.5, 7.0, 20.0, 60.0):
        assert unit_step(tau, a, b) == pytest.approx(_reference_step(tau, a, b), rel=1e-9,
                                                     abs=1e-12)
    assert unit_step(0.0, a, b) == 0.0
    assert unit_step(-1.0, a, b) == 0.0
    assert unit_step(1e4, a, b) == pytest.approx(1.0, abs=1e-12)


def test_record_sample_stores_block_means_and_compresses_when_full():
    buf = np.zeros(8)
    info = np.zeros(REC_SLOTS)
    record_reset(info)
    x = np.random.default_rng(7).standard_normal(64)
    for xk in x[:7]:
        record_sample(buf, info, xk)
    assert info[REC_COUNT] == 7 and info[REC_DECIM] == 1
    assert np.array_equal(buf[:7], x[:7])
    record_sample(buf, info, x[7])  # full: neighbours merged, blocks of 2 from now on
    assert info[REC_COUNT] == 4 and info[REC_DECIM] == 2
    assert buf[:4] == pytest.approx(x[:8].reshape(4, 2).mean(axis=1), rel=1e-15)
    for xk in x[8:56]:
        record_sample(buf, info, xk)
    # 56 samples in a buffer of 8: 7 blocks of 8 scans, each the mean of its scans
    assert info[REC_DECIM] == 8 and info[REC_COUNT] == 7
    assert buf[:7] == pytest.approx(x[:56].reshape(7, 8).mean(axis=1), rel=1e-13)
    for xk in x[56:64]:
        record_sample(buf, info, xk)
    # the eighth block fills the buffer: 4 blocks of 16
    assert info[REC_DECIM] == 16 and info[REC_COUNT] == 4
    assert buf[:4] == pytest.approx(x.reshape(4, 16).mean(axis=1), rel=1e-13)


def test_record_sample_compression_keeps_the_mean_of_the_record():
    buf = np.zeros(RECORD_BLOCKS)
    info = np.zeros(REC_SLOTS)
    record_reset(info)
    x = 3.0 + np.random.default_rng(8).standard_normal(5 * RECORD_BLOCKS + 123)
    for xk in x:
        record_sample(buf, info, xk)
    n, decim = int(info[REC_COUNT]), int(info[REC_DECIM])
    assert decim == 8
    assert n == len(x) // decim
    # the complete blocks hold every sample once: their mean is the mean of those samples
    assert np.mean(buf[:n]) == pytest.approx(np.mean(x[:n * decim]), rel=1e-13)
    assert buf[n - 1] == pytest.approx(np.mean(x[(n - 1) * decim:n * decim]), rel=1e-13)


# a pretest of plant 1 at h = 0.02 s: relay step after scan 499 (10 s freeze), back after
# scan 3499 (60 s pretest), record to the end of the dead-time hold; 3802 samples, no merging
FIT_H = 0.02
FIT_STEP, FIT_EDGE, FIT_N = 499, 3499, 3802


def _fit_record_of_plant_1(y0, noise=None, h=FIT_H, step=FIT_STEP, edge=FIT_EDGE, n=FIT_N):
    a, b = solve_ab(P1_THETA, P1_W1, P1_W2)
    st = state()
    _sopdt_record(st, P1_K, P1_THETA, a, b, y0, h, step, edge, n, noise)
    return st[0]


def _fit(s, h=FIT_H):
    theta_max = (s["record_scans"] - s["edge_scan"]) * h
    return fit_pretest(s["record"], s["record_info"], h, s["step_scan"], s["edge_scan"],
                       P1_W1, P1_W2, (0.0, 0.0), theta_max)


def test_fit_pretest_recovers_theta_gain_and_y0_of_a_noise_free_record():
    # a and b from the closed form with the exact frequencies of plant 1 are 20 and 12
    assert solve_ab(P1_THETA, P1_W1, P1_W2) == pytest.approx((20.0, 12.0), rel=1e-12)
    s = _fit_record_of_plant_1(0.0)
    assert s["record_info"][REC_DECIM] == 1
    theta, y0, gain = _fit(s)
    assert theta == pytest.approx(P1_THETA, abs=1e-6)
    assert y0 == pytest.approx(0.0, abs=1e-6)
    assert gain == pytest.approx(P1_K * B, rel=1e-6)


def test_fit_pretest_does_not_depend_on_the_pv_offset():
    # the same record shifted by 500 pv units gives the same fit (2e-7 s off without offset)
    theta0, _, gain0 = _fit(_fit_record_of_plant_1(0.0))
    theta, y0, gain = _fit(_fit_record_of_plant_1(500.0))
    assert theta == pytest.approx(theta0, abs=1e-5)
    assert y0 == pytest.approx(500.0, abs=1e-6)
    assert gain == pytest.approx(gain0, rel=1e-5)


def test_fit_pretest_on_a_merged_record():
    # h = 0.01 s: 8100 scans in 4096 blocks, merged into block means of 2; the fit evaluates
    # the model at the block centres
    s = _fit_record_of_plant_1(0.0, h=H, step=999, edge=7499, n=8100)
    assert s["record_info"][REC_DECIM] == 2
    theta, y0, gain = _fit(s, h=H)
    assert theta == pytest.approx(P1_THETA, abs=1e-5)
    assert gain == pytest.approx(P1_K * B, rel=1e-5)


@pytest.mark.parametrize("seed", [0, 1])
def test_fit_pretest_on_a_noisy_record(seed):
    # noise 1e-3 on a step of 0.2: the dead time to a few hundredths of a second
    s = _fit_record_of_plant_1(0.0, noise=white(FIT_N, 1e-3, seed))
    theta, y0, gain = _fit(s)
    assert theta == pytest.approx(P1_THETA, abs=0.05)
    assert gain == pytest.approx(P1_K * B, rel=0.01)
    assert y0 == pytest.approx(0.0, abs=3e-4)


@pytest.mark.parametrize("seed", [0, 1])
def test_refit_pretest_from_the_last_theta_finds_the_full_search_minimum(seed):
    # the refinement's refit searches a narrow bracket around the last theta; started near
    # the minimum, or far from it, or without a last theta, it gives the full search's fit
    s = _fit_record_of_plant_1(0.0, noise=white(FIT_N, 1e-3, seed))
    theta_max = (s["record_scans"] - s["edge_scan"]) * FIT_H
    full = _fit(s)
    for guess in (full[0] + 0.01, full[0] - 0.02, full[0] + 1.0, 0.05, math.nan):
        refit = refit_pretest(s["record"], s["record_info"], FIT_H, s["step_scan"],
                              s["edge_scan"], P1_W1, P1_W2, (0.0, 0.0), theta_max, guess)
        assert refit[0] == pytest.approx(full[0], abs=1e-4)
        assert refit[1] == pytest.approx(full[1], abs=1e-6)
        assert refit[2] == pytest.approx(full[2], rel=1e-5)


def test_fit_pretest_of_a_short_record_gives_nan():
    s = _fit_record_of_plant_1(0.0, step=2, edge=8, n=15)
    assert all(math.isnan(v) for v in _fit(s))


# --- refine -> tune ----------------------------------------------------------------------------


def _measure_model(K, theta, a, b, tp, ku2, period1_guess, period2_guess):
    """The experiment's measurements of the SOPDT model itself (self-consistent)."""
    tpr = tp[0]
    work = new_record(TUNER_STATE)[0]
    p1r, a1 = model_cycle(K, theta, a, b, H, Loop.RELAY, 0.0, B, tpr["relay_hysteresis"], 1,
                          period1_guess, tpr, work)
    ku1 = 4.0 * B / (math.pi * a1)
    slope1 = tpr["sat_slope_factor"] * ku1
    p1, _ = model_cycle(K, theta, a, b, H, Loop.SATURATION, slope1, B, 0.0, 1, p1r, tpr, work)
    slope2 = tpr["sat_slope_factor"] * ku2
    p2, _ = model_cycle(K, theta, a, b, H, Loop.SATURATION_INTEGRAL, slope2, B, 0.0, 1,
                        period2_guess, tpr, work)
    return dict(
        K=K, K_pretest=K, dead_time=theta, amplitude1=a1, Ku1=ku1, period1_relay=p1r,
        slope1=slope1, period1=p1, omega1=2.0 * math.pi / p1, slope2=slope2, period2=p2,
        omega2=2.0 * math.pi / p2,
    )


_P1_MEAS = {}


def p1_measurements():
    """Plant 1's measurements: the model's own relay cycles, and the limit-cycle delay the
    relay1 phase measured on the discrete plant 1."""
    if not _P1_MEAS:
        tp = params()
        _P1_MEAS.update(
            _measure_model(P1_K, P1_THETA, P1_T1 * P1_T2, P1_T1 + P1_T2, tp, P1_KU2,
                           2.0 * math.pi / P1_W1, 2.0 * math.pi / P1_W2)
        )
        _P1_MEAS["limit_cycle_delay"] = float(p1_closed_loop()[1][0]["limit_cycle_delay"])
    return dict(_P1_MEAS)


def _refine_from(meas, tp, max_calls=100, st=None):
    """Compute, then refine scans until it leaves; (next phase, refine calls, state)."""
    st = state(**meas) if st is None else st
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
    # the model's relay cycle is that of the plant (same discretisation)
    seen, st = p1_closed_loop()
    # (to the detectors' tolerances: the two runs need not settle on the same cycle)
    assert m["amplitude1"] == pytest.approx(st[0]["amplitude1"], rel=1e-3)
    assert m["period1_relay"] == pytest.approx(st[0]["period1_relay"], rel=1e-4)


def test_refine_converges_to_the_true_model_from_its_own_measurements():
    tp = params(refine=True, refine_max_iter=30, refine_tol=1e-5)
    m = p1_measurements()
    nxt, n, st = _refine_from(m, tp)
    s = st[0]
    assert nxt == Phase.FIT  # the refinement hands over to the record fit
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
    # the first model's relay-cycle amplitude is close to the measured one: same plant
    assert s["amplitude1_model"] == pytest.approx(m["amplitude1"], rel=0.01)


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
    assert nxt == Phase.FIT  # the refinement hands over to the record fit
    assert n == 1
    assert st[0]["refined"] == 0
    assert st[0]["refine_iter"] == 1
    assert st[0]["error_id"] == ErrorId.NONE


def test_refine_dead_time_rule_takes_the_limit_cycle_delay():
    # the pretest saw a short dead time (1.5 s): that model misses the measured relay-cycle
    # amplitude, so the limit-cycle delay (2.3 s here) becomes the dead time
    m = p1_measurements()
    m.update(dead_time=1.5, limit_cycle_delay=2.3)
    tp = params()
    st = state(**m)
    scan(phase_compute, st, tp, 0.0)
    assert st[0]["theta_c"] > 2.3  # below the cap
    assert scan(phase_refine, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    assert abs(s["amplitude1_model"] / m["amplitude1"] - 1.0) > tp[0]["mismatch_tol"]
    assert s["high_order"] == 1
    assert s["theta_source"] == THETA_LIMIT_CYCLE
    assert s["theta"] == 2.3 and s["rtheta"] == 2.3
    a, b = solve_ab(2.3, m["omega1"], m["omega2"])
    assert (s["a"], s["b"]) == pytest.approx((a, b), rel=1e-14)


def test_refine_dead_time_rule_caps_at_theta_c():
    m = p1_measurements()
    m.update(dead_time=2.0)  # measured limit-cycle delay ~3.9 s > theta_c ~ 2.47 s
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


def test_refine_dead_time_rule_ignores_the_limit_cycle_delay_itself():
    # the rule judges the amplitude only: a limit-cycle delay twice the plant's, with the
    # amplitude the model predicts, is no sign of unmodelled lag
    m = p1_measurements()
    m["limit_cycle_delay"] *= 2.0
    nxt, _, st = _refine_from(m, params())
    s = st[0]
    assert nxt == Phase.FIT  # the refinement hands over to the record fit
    assert s["high_order"] == 0
    assert s["theta_source"] == THETA_PRETEST and s["rtheta"] == P1_THETA
    assert s["refined"] == 1


def test_refine_theta_source_matches_the_theta_used_when_the_cap_is_below_the_dead_time():
    # The mismatch rule fires (the measured amplitude is 10 % above the model's), but the cap
    # theta_c is below the pretest dead time, so the dead time is kept. The model is then
    # still based on the pretest dead time and theta_source must say so.
    m = p1_measurements()
    m["amplitude1"] *= 1.1
    m["Ku1"] = 4.0 * B / (math.pi * m["amplitude1"])
    tp = params()
    nxt, _, st = _refine_from(m, tp)
    s = st[0]
    assert nxt == Phase.FIT  # the refinement hands over to the record fit
    assert s["theta_c"] < P1_THETA < m["limit_cycle_delay"]
    assert s["high_order"] == 1  # the mismatch was seen
    assert s["theta"] == P1_THETA  # the pretest dead time was kept
    assert s["theta_source"] == THETA_PRETEST


@pytest.mark.parametrize("noise_std, fires", [(0.0, True), (1e-3, False)])
def test_refine_dead_time_rule_allows_for_the_noise(noise_std, fires):
    # the measured amplitude 5 % above the plant's: beyond mismatch_tol (3 %) noise-free, but
    # within it plus 3 noise std over the amplitude (about 5.7 % for noise 1e-3). (For plant 1
    # the cap theta_c is below the dead time, so the dead time is kept either way.)
    m = p1_measurements()
    m["amplitude1"] *= 1.05
    tp = params()
    st = state(**m)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    st[0]["noise_std"] = noise_std  # (set after compute: no record to fit here)
    assert scan(phase_refine, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    gap = abs(s["amplitude1"] / s["amplitude1_model"] - 1.0)
    assert tp[0]["mismatch_tol"] < gap < tp[0]["mismatch_tol"] + 3.0 * 1e-3 / s["amplitude1"]
    assert s["high_order"] == (1 if fires else 0)
    assert s["theta_source"] == THETA_PRETEST and s["rtheta"] == P1_THETA


def test_refine_dead_time_rule_with_inconsistent_model_fails():
    # a low Ku1 puts theta_c near pi/w1; a long limit-cycle delay then gives a < 0
    m = p1_measurements()
    m.update(Ku1=0.6, amplitude1=4.0 * B / (math.pi * 0.6), limit_cycle_delay=5.5)
    tp = params(record_fit=False)
    st = state(**m)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    assert st[0]["theta_c"] > 5.5
    assert scan(phase_refine, st, tp, 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT
    # with the record fit the test goes on to the fit, without a closed form
    st = state(**m)
    tp = params()
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    assert scan(phase_refine, st, tp, 0.0) == Phase.FIT
    assert st[0]["error_id"] == ErrorId.NONE and st[0]["form"] == ModelForm.NONE


def test_noisy_refine_refits_the_dead_time_with_the_corrected_frequencies():
    # noisy: compute fits theta to the record with the biased measured frequencies; each
    # refinement re-fits it with the corrected ones, which converge to the true frequencies,
    # so the dead time and the model converge to the plant's
    m = p1_measurements()
    m.update(dead_time=3.3, noise_std=1e-3, step_sign=1.0, plant_sign=1.0)
    st = state(**m)
    _sopdt_record(st, P1_K, P1_THETA, P1_T1 * P1_T2, P1_T1 + P1_T2, 0.0, H, 999, 2999, 3640)
    tp = params(refine_max_iter=60)
    nxt, n, st = _refine_from(m, tp, st=st)
    s = st[0]
    assert nxt == Phase.FIT  # the refinement hands over to the record fit
    assert s["error_id"] == ErrorId.NONE
    assert s["theta_source"] == THETA_STEP_FIT
    assert s["refined"] == 1
    assert abs(s["rtheta"] - P1_THETA) < 0.2 * abs(s["theta"] - P1_THETA)  # better than compute
    assert s["rtheta"] == pytest.approx(P1_THETA, abs=2e-3)
    assert s["K"] == pytest.approx(P1_K, rel=1e-4)
    assert s["rT1"] == pytest.approx(P1_T1, rel=2e-3)
    assert s["rT2"] == pytest.approx(P1_T2, rel=2e-3)


def _noisy_refine_state():
    m = p1_measurements()
    m.update(dead_time=3.3, noise_std=1e-3, step_sign=1.0, plant_sign=1.0)
    st = state(**m)
    _sopdt_record(st, P1_K, P1_THETA, P1_T1 * P1_T2, P1_T1 + P1_T2, 0.0, H, 999, 2999, 3640)
    return st


def test_noisy_refine_takes_the_amplitude_slope_once_at_the_first_dead_time():
    # the amplitude-matched dead time is a Newton step whose slope is the secant of the
    # closed-form model's relay amplitude over AMPLITUDE_STEP theta, taken at the first
    # dead time only
    st = _noisy_refine_state()
    tp = params(refine_max_iter=60)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    assert math.isnan(s["amplitude_slope"])
    theta0 = s["rtheta"]
    assert scan(phase_refine, st, tp, 0.0) == Phase.REFINE
    step = max(AMPLITUDE_STEP * theta0, 2.0 * H)

    def amplitude(theta):  # of the closed-form model with this dead time
        a, b = solve_ab(theta, s["omega1_eff"], s["omega2_eff"], s["filter_delay"])
        work = new_record(TUNER_STATE)[0]
        return model_cycle(s["K"], theta, a, b, H, Loop.RELAY, 0.0, B, s["hysteresis"],
                           s["filter_scans"], s["period1_relay"], tp[0], work)[1]

    slope = s["amplitude_slope"]
    assert slope == pytest.approx((amplitude(theta0 + step) - amplitude(theta0)) / step,
                                  rel=1e-12)
    assert slope > 0.0
    for _ in range(60):
        if scan(phase_refine, st, tp, 0.0) != Phase.REFINE:
            break
    assert s["rtheta"] != theta0  # the dead time moved, the slope stayed
    assert s["amplitude_slope"] == slope


def test_noisy_refine_newton_step_starts_from_a_known_amplitude():
    # the first iteration has simulated the model's relay amplitude at this theta for the
    # dead-time rule: the Newton step takes that amplitude instead of simulating it again
    st = _noisy_refine_state()
    tp = params(refine_max_iter=60)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    assert scan(phase_refine, st, tp, 0.0) == Phase.REFINE  # takes the slope
    s = st[0]
    theta, slope, measured = s["rtheta"], s["amplitude_slope"], s["amplitude1"]
    a, b = solve_ab(theta, s["omega1_eff"], s["omega2_eff"], s["filter_delay"])
    work = new_record(TUNER_STATE)[0]
    simulated = model_cycle(s["K"], theta, a, b, H, Loop.RELAY, 0.0, B, s["hysteresis"],
                            s["filter_scans"], s["period1_relay"], tp[0], work)[1]
    for known in (0.99 * measured, 1.003 * measured):
        assert _amplitude_dead_time(s, tp[0], a, b, H, known) == pytest.approx(
            theta + (measured - known) / slope, rel=1e-12)
    assert _amplitude_dead_time(s, tp[0], a, b, H, math.nan) == pytest.approx(
        theta + (measured - simulated) / slope, rel=1e-12)


def test_noisy_refine_reuses_the_record_fit_while_the_frequencies_stay():
    # the record fit depends on w1 and w2 alone: a refinement iteration with the frequencies
    # of the last fit does not read the record again (here emptied after compute's fit)
    st = _noisy_refine_state()
    tp = params(refine_max_iter=60)
    assert scan(phase_compute, st, tp, 0.0) == Phase.REFINE
    s = st[0]
    theta_fit, K_fit = s["record_theta"], s["K"]
    assert (s["record_w1"], s["record_w2"]) == (s["omega1_eff"], s["omega2_eff"])
    record_reset(s["record_info"])  # a fit now would fail (too short a record)
    scan(phase_refine, st, tp, 0.0)
    assert s["error_id"] == ErrorId.NONE
    assert s["record_theta"] == theta_fit and s["K"] == K_fit
    # once the frequencies move, the record is fitted again (and fails on the empty record)
    for _ in range(60):
        if s["omega1_eff"] != s["record_w1"] or scan(phase_refine, st, tp, 0.0) != Phase.REFINE:
            break
    assert s["omega1_eff"] != s["omega1"]
    scan(phase_refine, st, tp, 0.0)
    assert math.isnan(s["record_theta"])


# --- fit -> tune -------------------------------------------------------------------------------


def _oe_state(plant, n, spec=None, **fields):
    """A state after the experiment: the whole-test record of plant = (K, theta, a, b), the
    model K e^{-theta s}/(a s^2+b s+1), or of the PlantSpec ``spec`` of gain K when given
    (relay +B for n/4 scans, back to 0 for n/4, then an ideal relay on pv), and the state
    ``fields``."""
    K, theta, a, b = plant
    from autotuner.oe_fit import oe_record_sample
    from plant_sim.quality import sopdt

    if "K" in fields:  # the pretest measured the gain in use
        fields.setdefault("K_pretest", fields["K"])
    st = state(**fields)
    s = st[0]
    oe_record_reset(s["oe_info"])
    dp = discretize(spec if spec is not None else sopdt(K, theta, a=a, b=b), H)
    ps = dp.new_state(0.0)
    rel = 0.0
    for k in range(n):
        y = output(dp, ps)
        rel = B if k < n // 4 else (0.0 if k < n // 2 else math.copysign(B, -K * y))
        oe_record_sample(s["oe_u"], s["oe_y"], s["oe_info"], rel, y)
        advance(dp, ps, rel)
    return st


def _fit_to_tune(st, tp, max_scans=200):
    nxt, j = drive(phase_fit, Phase.FIT, st, tp, lambda j: 0.0, max_scans)
    assert nxt == Phase.TUNE, (nxt, st[0]["error_id"])
    return j


def test_fit_recovers_the_plant_from_the_record_and_is_chosen():
    st = _oe_state((P1_K, P1_THETA, 20.0, 12.0), 40000, K=P1_K, plant_sign=1.0, theta=3.2,
                   a=23.0, b=12.8, form=ModelForm.OVERDAMPED, relay_out=0.3, omega1=P1_W1,
                   Tm=5.2, theta_c=2.38)
    tp = params()
    j = _fit_to_tune(st, tp)
    s = st[0]
    assert j <= tp[0]["fit_max_iter"] + 1
    assert s["relay_out"] == 0.0 and s["error_id"] == ErrorId.NONE
    assert s["fitted"] == 1 and s["fK"] == P1_K  # the gain is the pretest's
    assert s["ftheta"] == pytest.approx(P1_THETA, abs=1e-3)
    assert s["fa"] == pytest.approx(20.0, rel=1e-3)
    assert s["fb"] == pytest.approx(12.0, rel=1e-4)
    assert s["model_used"] == Candidate.RECORD_FIT
    fits = s["cand_fit"]
    assert fits[Candidate.RECORD_FIT] > fits[Candidate.CLOSED_FORM] > fits[Candidate.CRITICAL]
    assert math.isnan(fits[Candidate.REFINED])  # not refined: no such candidate
    assert fits[Candidate.RECORD_FIT] > 99.99


@pytest.mark.parametrize("deferred", [False, True])
def test_a_short_record_takes_as_many_fit_steps_a_scan_as_one_full_records_work(deferred):
    """A record of a sixteenth of OE_BLOCKS: sixteen Levenberg-Marquardt steps a scan, the
    same iterates as one a scan; on a deferred record (its scans hold the output at u0
    before the second experiment) one a scan."""
    from autotuner.oe_fit import FIT_ITER, OE_BLOCKS, OE_LIMIT, oe_fit_step

    n = OE_BLOCKS // 16
    fields = dict(K=P1_K, plant_sign=1.0, theta=3.2, a=23.0, b=12.8, omega1=P1_W1,
                  form=ModelForm.OVERDAMPED, relay_out=0.3, Tm=5.2, theta_c=2.38)
    st = _oe_state((P1_K, P1_THETA, 20.0, 12.0), n, **fields)
    if deferred:
        st[0]["oe_info"][OE_LIMIT] = n
    tp = params()
    assert scan(phase_fit, st, tp, 0.0) == Phase.FIT  # the fit starts
    start = st[0]["oe_fit"].copy()
    assert scan(phase_fit, st, tp, 0.0) == Phase.FIT
    steps = 1 if deferred else 16
    assert st[0]["oe_fit"][FIT_ITER] == steps
    s = st[0]
    for _ in range(steps):
        oe_fit_step(start, s["oe_u"], s["oe_y"], s["oe_info"], H, False, P1_K, 60)
    np.testing.assert_array_equal(start, s["oe_fit"])


@pytest.mark.parametrize("se, predicted, freed", [
    (0.002, 0, False),  # a settled pretest 1 % off by 10 standard errors: its gain is kept
    (0.02, 0, True),  # within 1 standard error: the whole record's gain is the finer one
    # 3.5 standard errors off: the pretest's own noise does that 5 times in 10,000, and its
    # error is not kept (GAIN_AGREEMENT); at 4.5 it is
    (0.02 / 3.5, 0, True),
    (0.02 / 4.5, 0, False),
    (0.002, 2, True),  # unsettled (PRETEST_UNSETTLED): the gain that fits the step better
])
def test_noisy_fit_frees_the_gain_only_as_far_as_the_pretest_allows(se, predicted, freed):
    n = 40000
    st = _oe_state((P1_K, P1_THETA, 20.0, 12.0), n, K=1.01 * P1_K, plant_sign=1.0, theta=3.2,
                   a=23.0, b=12.8, form=ModelForm.OVERDAMPED, omega1=P1_W1, Tm=5.2,
                   theta_c=2.38, noise_std=1e-3, K_pretest_se=se, pretest_predicted=predicted,
                   edge_scan=n // 4 - 1)
    _fit_to_tune(st, params(), max_scans=400)
    s = st[0]
    assert s["fitted"] == 1 and s["model_used"] == Candidate.RECORD_FIT
    if freed:
        assert s["fK"] == pytest.approx(P1_K, rel=1e-4)
    else:
        assert s["fK"] == 1.01 * P1_K


@pytest.mark.parametrize("pretest, se, from_model", [
    (1.001, 0.002, True),  # the gain model agrees with the pretest: its gain replaces the fit's
    (1.003, 1e-5, False),  # a pretest 300 standard errors from it: the gain model is not taken
])
def test_noisy_fit_takes_the_gain_models_gain_of_a_higher_order_record(pretest, se,
                                                                       from_model):
    """Three lags 4, 1.5, 0.8 s behind 0.5 s: the SOPDT fit's free gain is biased by the
    shape of the transients; the gain model explains the record far beyond the noise and
    finds the static gain."""
    spec = PlantSpec.from_factored(2.0, (4.0, 1.5, 0.8), (), 0.5)
    st = _oe_state((2.0, 0.0, 0.0, 0.0), 40000, spec=spec, K=2.0 * pretest,
                   plant_sign=1.0, theta=1.0, a=5.0, b=6.0, form=ModelForm.OVERDAMPED,
                   omega1=0.6, Tm=2.4, theta_c=1.0, noise_std=1e-3, K_pretest_se=2.0 * se,
                   pretest_predicted=0, edge_scan=40000 // 4 - 1)
    _fit_to_tune(st, params(), max_scans=400)
    s = st[0]
    assert s["fitted"] == 1 and s["model_used"] == Candidate.RECORD_FIT
    assert s["K_gain_model"] == pytest.approx(2.0, rel=1e-4)
    assert s["gain_from_model"] == int(from_model)
    assert s["step_approx"] == int(from_model)
    if from_model:  # (times its step approximation's gain in the index's norm)
        assert s["fK"] == s["K_gain_model"] * s["step_gain"]
        assert s["step_gain"] == pytest.approx(1.0, abs=1e-3)
    else:
        assert abs(s["fK"] / 2.0 - 1.0) > 5e-4  # the SOPDT fit's free gain


def _gain_fits(last, kept, noise_std=1e-3):
    """A state holding two gain-model fits, (gain, residual) each, after a pretest of gain
    2.0 with a standard error of 0.01."""
    st = state(K_pretest=2.0, K_pretest_se=0.01, plant_sign=1.0, noise_std=noise_std)
    s = st[0]
    for fit, (K, sse) in ((s["oe_fit"], last), (s["gain_fit_kept"], kept)):
        fit[FIT_K] = K
        fit[FIT_SSE] = sse
    return st


@pytest.mark.parametrize("last, kept, agreeing_first, keeps_last", [
    ((2.05, 1.0), (2.0, 2.0), False, True),  # the lower residual, whatever the gain
    ((2.0, 2.0), (2.05, 1.0), False, False),
    ((2.05, 1.0), (2.0, 2.0), True, False),  # 5 standard errors off: no better
    ((2.0, 2.0), (2.05, 1.0), True, True),
    ((2.02, 1.0), (2.0, 2.0), True, True),  # both within 3 standard errors: the residual
    ((2.05, 1.0), (1.9, 2.0), True, True),  # neither: the residual
])
def test_the_better_gain_model_is_the_lower_residual_or_first_one_whose_gain_agrees(
        last, kept, agreeing_first, keeps_last):
    st = _gain_fits(last, kept)
    _keep_better_gain_model(st[0], agreeing_first)
    fit = st[0]["oe_fit"]
    assert (fit[FIT_K], fit[FIT_SSE]) == (last if keeps_last else kept)


@pytest.mark.parametrize("last, keeps_last", [
    ((2.5, 1.0), True),  # noise-free any distance from the pretest agrees: the residual
    ((-2.0, 1.0), False),  # the wrong sign never does
])
def test_noise_free_a_gain_model_agrees_by_its_sign_alone(last, keeps_last):
    kept = (2.0, 2.0)
    st = _gain_fits(last, kept, noise_std=0.0)
    _keep_better_gain_model(st[0], True)
    fit = st[0]["oe_fit"]
    assert (fit[FIT_K], fit[FIT_SSE]) == (last if keeps_last else kept)


def test_noisy_fit_finds_the_gain_behind_a_right_half_plane_zero():
    """Four lags 4, 1.5, 0.8, 0.5 s, a zero (1 - 2 s) and 0.5 s: the gain model's second
    start reaches the zero the SOPDT fit took for dead time, and with its further lag it has
    the process's form and gives the static gain."""
    spec = PlantSpec.from_factored(2.0, (4.0, 1.5, 0.8, 0.5), (-2.0,), 0.5)
    st = _oe_state((2.0, 0.0, 0.0, 0.0), 40000, spec=spec, K=2.002, plant_sign=1.0,
                   theta=2.0, a=5.0, b=6.0, form=ModelForm.OVERDAMPED, omega1=0.4, Tm=2.4,
                   theta_c=2.0, noise_std=1e-3, K_pretest_se=0.004, pretest_predicted=0,
                   edge_scan=40000 // 4 - 1)
    _fit_to_tune(st, params(), max_scans=400)
    s = st[0]
    assert s["gain_from_model"] == 1 and s["model_used"] == Candidate.RECORD_FIT
    assert s["K_gain_model"] == pytest.approx(2.0, rel=1e-4)
    assert s["fK"] == s["K_gain_model"] * s["step_gain"]
    assert s["oe_fit"][FIT_LEAD] < 0.0 and s["oe_fit"][FIT_NP] == 6
    assert s["oe_fit"][FIT_SSE] < s["gain_fit_kept"][FIT_SSE]


@pytest.mark.parametrize("noise_std", [1e-3, 0.0])
def test_the_gain_models_step_approximation_is_tuned_from(noise_std):
    """Two lags of 4 s, one of 1 s and a zero at 0.5 s behind 0.3 s: the SOPDT that fits the
    relay record best is not the one that fits the step (8 times the best SOPDT's step
    index); with noise and without, the SOPDT fitted to the gain model's step is chosen,
    within 1.5 times the best SOPDT's index."""
    from plant_sim.reference import ar_index, ar_reference, best_sopdt

    spec = PlantSpec.from_factored(2.0, (4.0, 4.0, 1.0), (0.5,), 0.3)
    n = 60000
    st = _oe_state((2.0, 0.0, 0.0, 0.0), n, spec=spec, K=2.0, plant_sign=1.0, theta=0.8,
                   a=16.0, b=8.5, form=ModelForm.OVERDAMPED, omega1=0.3, Tm=4.0,
                   theta_c=0.8, noise_std=noise_std, K_pretest_se=0.002, pretest_predicted=0,
                   edge_scan=n // 4 - 1)
    _fit_to_tune(st, params(), max_scans=400)
    s = st[0]
    assert s["step_approx"] == 1 and s["model_used"] == Candidate.RECORD_FIT
    if noise_std == 0.0:
        assert s["K_gain_model"] == 2.0  # held at the pretest's exact gain
    assert s["fK"] == s["K_gain_model"] * s["step_gain"]  # (the step fit's in the index's norm)
    ref = ar_reference(spec)
    best = best_sopdt(spec, ref)["I"]
    assert ar_index(ref, s["fK"], s["ftheta"], s["fa"], s["fb"]) <= 1.5 * best


def test_a_leads_step_approximation_fits_below_the_measured_dead_time():
    """Two lags of 4 s, a zero at 1 s and 0.3 s of dead time, noise-free: the SOPDT that
    follows the step best has no dead time, and the step fit held at the measured 0.3 s
    leaves twice its index. Held at that floor, the step fit fits again without it (1.5
    times the best index); the floored model is kept as the alternative the tuning is
    checked on."""
    from plant_sim.reference import ar_index, ar_reference, best_sopdt

    spec = PlantSpec.from_factored(2.0, (4.0, 4.0), (1.0,), 0.3)
    n = 60000
    st = _oe_state((2.0, 0.0, 0.0, 0.0), n, spec=spec, K=2.0, plant_sign=1.0, theta=0.3,
                   dead_time=0.3, a=16.0, b=8.5, form=ModelForm.OVERDAMPED, omega1=0.5,
                   Tm=4.0, theta_c=0.3, edge_scan=n // 4 - 1)
    _fit_to_tune(st, params(), max_scans=600)
    s = st[0]
    assert s["step_approx"] == 1 and s["model_used"] == Candidate.RECORD_FIT
    assert s["floored"][0] == pytest.approx(0.3, rel=1e-6)  # held at the floor
    assert s["ftheta"] < 0.1
    ref = ar_reference(spec)
    best = best_sopdt(spec, ref)["I"]
    index = ar_index(ref, s["fK"], s["ftheta"], s["fa"], s["fb"])
    assert index <= 1.5 * best
    assert index < 0.8 * ar_index(ref, 2.0, *s["floored"])


def test_noise_free_fit_of_an_sopdt_record_takes_no_gain_model():
    """Noise-free, the record fit of an SOPDT record is exact: the gain model (its gain held
    at the pretest's) cannot halve its residual and is not taken."""
    st = _oe_state((P1_K, P1_THETA, 20.0, 12.0), 40000, K=P1_K, plant_sign=1.0, theta=3.2,
                   a=23.0, b=12.8, form=ModelForm.OVERDAMPED, omega1=P1_W1, Tm=5.2,
                   theta_c=2.38)
    _fit_to_tune(st, params(), max_scans=400)
    s = st[0]
    assert s["gain_from_model"] == 0 and s["step_approx"] == 0
    assert s["fK"] == P1_K and s["model_used"] == Candidate.RECORD_FIT
    assert s["ftheta"] == pytest.approx(P1_THETA, abs=1e-3)


def test_a_step_fit_that_does_not_follow_the_step_is_no_model():
    """The SOPDT fit to the gain model's step replaces the record fit's shape only when it
    leaves at most STEP_FIT_MAX_RESIDUAL of the step's sum of squares."""
    for sse, taken in ((0.5, False), (1e-4, True)):
        st = state(ftheta=1.0, fa=2.0, fb=3.0, step_approx=0)
        sf = st[0]["step_fit"]
        sf[FIT_DONE], sf[FIT_SST], sf[FIT_SSE] = 1.0, 1.0, sse
        sf[FIT_THETA], sf[FIT_LNA], sf[FIT_LNB] = 5e5, math.log(4.0), math.log(5.0)
        assert _step_fit_scan(st[0], params()[0]) == 1
        assert st[0]["step_approx"] == int(taken)
        assert st[0]["ftheta"] == (5e5 if taken else 1.0)


def test_noisy_fit_of_an_sopdt_record_keeps_the_sopdt_gain():
    """The gain model lowers an SOPDT record's residual by no more than the noise: its gain
    is not taken, and it is not fitted from its second start (a zero in the right half
    plane) or with the further lag."""
    n = 40000
    st = _oe_state((P1_K, P1_THETA, 20.0, 12.0), n, K=P1_K, plant_sign=1.0, theta=3.2,
                   a=23.0, b=12.8, form=ModelForm.OVERDAMPED, omega1=P1_W1, Tm=5.2,
                   theta_c=2.38, noise_std=1e-3, K_pretest_se=0.01, pretest_predicted=0,
                   edge_scan=n // 4 - 1)
    _fit_to_tune(st, params(), max_scans=400)
    s = st[0]
    assert math.isfinite(s["K_gain_model"]) and s["gain_from_model"] == 0
    assert s["fK"] == pytest.approx(P1_K, rel=1e-4)
    assert s["oe_fit"][FIT_NP] == 5 and s["oe_fit"][FIT_LEAD] > 0.0  # the first start's


def test_fit_without_a_closed_form_starts_from_the_relay_frequency():
    st = _oe_state((-1.5, 0.9, 4.0 * 0.7, 4.7), 30000, K=-1.5, plant_sign=-1.0, omega1=0.9,
                   dead_time=0.8, form=ModelForm.NONE, Tm=math.nan, theta_c=math.nan)
    _fit_to_tune(st, params())
    s = st[0]
    assert s["model_used"] == Candidate.RECORD_FIT
    assert (s["ftheta"], s["fa"], s["fb"]) == pytest.approx((0.9, 2.8, 4.7), rel=2e-3)


def test_fit_starts_from_the_relay_frequency_lag_when_it_fits_better_than_the_candidates():
    # a closed form and a critically damped model that fit the record worse than its mean
    # (a lightly damped ringing, a lag 50 times too long): the critically damped lag of 1/w1
    # fits it better, the fit starts from there and recovers the plant (from such a
    # candidate it once ended in a model with no response in the record, a fit of 0 %)
    st = _oe_state((-1.5, 0.9, 4.0 * 0.7, 4.7), 30000, K=-1.5, plant_sign=-1.0, omega1=0.9,
                   dead_time=0.8, theta=0.8, a=1.0, b=0.05, form=ModelForm.UNDERDAMPED,
                   Tm=50.0, theta_c=0.1)
    s = st[0]
    s["oe_fit"][FIT_SST] = oe_sst(s["oe_y"], s["oe_info"])
    assert _fit_start(s, H) == pytest.approx((0.8, 1.0 / 0.81, 2.0 / 0.9), rel=1e-12)
    assert s["cand_fit"][Candidate.CLOSED_FORM] < 0.0 and s["cand_fit"][Candidate.CRITICAL] < 0.0
    _fit_to_tune(st, params())
    assert s["model_used"] == Candidate.RECORD_FIT
    assert (s["ftheta"], s["fa"], s["fb"]) == pytest.approx((0.9, 2.8, 4.7), rel=2e-3)


def test_fit_without_a_record_keeps_the_refined_model_else_fails():
    st = state(K=P1_K, plant_sign=1.0, refined=1, rtheta=3.0, ra=20.0, rb=12.0,
               form=ModelForm.OVERDAMPED, theta=3.0, a=20.5, b=12.1, omega1=P1_W1)
    oe_record_reset(st[0]["oe_info"])
    _fit_to_tune(st, params())
    assert st[0]["fitted"] == 0 and st[0]["model_used"] == Candidate.REFINED
    st = state(K=P1_K, plant_sign=1.0, form=ModelForm.NONE, omega1=P1_W1, Tm=math.nan,
               theta_c=math.nan)
    oe_record_reset(st[0]["oe_info"])
    assert scan(phase_fit, st, params(), 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT


@pytest.mark.parametrize(
    "used, model",
    [(Candidate.RECORD_FIT, (2.0, 3.01, 19.9, 11.95)), (Candidate.CRITICAL, (2.0, 2.4, 25.0, 10.0)),
     (Candidate.CLOSED_FORM, (2.0, 3.0, 20.5, 12.1)), (Candidate.REFINED, (2.0, 3.0, 20.0, 12.0))],
)
def test_tune_from_the_candidate_the_fit_chose(used, model):
    tp = params(rule="simc", tau_c=0.0)
    st = _tune_state(model_used=used, fK=2.0, ftheta=3.01, fa=19.9, fb=11.95, Tm=5.0,
                     theta_c=2.4)
    assert scan(phase_tune, st, tp, 0.0) == Phase.IDLE
    s = st[0]
    expected = tune(RULE_SIMC, *model, 0.0, 2.37, 2.0 * math.pi / 0.3874)
    assert (s["new_kp"], s["new_ti"], s["new_td"]) == pytest.approx(expected, rel=1e-15)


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
    tp = params(rule="simc", tau_c=0.0, tune_from_refined=from_refined, record_fit=False)
    st = _tune_state(refined=refined)
    assert scan(phase_tune, st, tp, 0.0) == Phase.IDLE
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    assert s["relay_out"] == 0.0
    theta, a, b = model
    expected = tune(RULE_SIMC, P1_K, theta, a, b, 0.0, 2.37, 2.0 * math.pi / 0.3874)
    assert (s["new_kp"], s["new_ti"], s["new_td"]) == pytest.approx(expected, rel=1e-15)


def test_tune_simc_of_the_true_plant_1_model():
    tp = params(rule="simc", tau_c=0.0, record_fit=False)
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
    assert s["new_kp"] == pytest.approx(0.2 * 2.37)  # the "no overshoot" Ziegler-Nichols
    assert s["new_ti"] == pytest.approx(tu / 2.0)


@pytest.mark.parametrize("field", ["a", "b", "K"])
def test_tune_invalid_model_gives_measurements_inconsistent(field):
    tp = params(tune_from_refined=False)
    st = _tune_state(**{field: math.nan})
    assert scan(phase_tune, st, tp, 0.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.MEASUREMENTS_INCONSISTENT


# the sample time against what was measured (h = 0.01 s; the model's smaller lag is 2 s)


def _sampling_state(**kw):
    fields = dict(dead_time=3.0, period1_relay=16.0, recommended_sample_time=math.nan)
    fields.update(kw)
    return _tune_state(**fields)


def test_tune_with_a_fine_sample_time_warns_nothing():
    st = _sampling_state()
    assert scan(phase_tune, st, params(), 0.0) == Phase.IDLE
    s = st[0]
    assert s["error_id"] == ErrorId.NONE and s["warnings"] == 0
    assert math.isnan(s["recommended_sample_time"])


@pytest.mark.parametrize(
    "fields, recommended",
    [
        (dict(period1_relay=0.19), 0.19 / 20.0),  # 19 scans per relay period
        (dict(theta=0.05, dead_time=0.05), 0.005),  # 5 scans per dead time
        (dict(a=10.0 * 0.05, b=10.05), 0.005),  # the smaller lag T2 = 0.05 s
        (dict(a=0.0064, b=0.1), 0.008),  # underdamped: sqrt(a) = 0.08 s
        (dict(theta_source=THETA_LIMIT_CYCLE, theta=0.08), 0.008),  # counted in scans too
        (dict(theta_source=THETA_CRITICAL_CAP, dead_time=0.09), 0.009),  # the timer's
        (dict(dead_time=0.0, period1_relay=0.19, model_used=Candidate.RECORD_FIT, fK=P1_K,
              ftheta=3.0, fa=20.0, fb=12.0), 0.001),  # the timer's dead time is below one
        # scan at a sample time the relay period does not support
    ],
)
def test_tune_warns_a_coarse_sample_time_and_recommends_one(fields, recommended):
    st = _sampling_state(**fields)
    assert scan(phase_tune, st, params(), 0.0) == Phase.IDLE
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    # a dead time of a few scans on these lags: the guard may detune (its own bit)
    assert s["warnings"] & ~WarningBit.DETUNED == WarningBit.SAMPLE_TIME_TOO_COARSE
    assert s["recommended_sample_time"] == pytest.approx(recommended, rel=1e-9)


@pytest.mark.parametrize(
    "fields",
    [
        dict(period1_relay=0.199),  # 19.9 scans: within the slack
        # no dead time read by the timer at a fine relay period: the record fit's model's
        # effective delay (3 s + 2 s / 2) stands for it, not one scan
        dict(dead_time=0.0, model_used=Candidate.RECORD_FIT, fK=P1_K, ftheta=3.0, fa=20.0,
             fb=12.0),
        dict(theta_source=THETA_CRITICAL_CAP, theta=0.05),  # theta_c is not counted in scans
        dict(theta_source=THETA_STEP_FIT, theta=0.05, dead_time=0.02,
             noise_std=1e-3),  # fitted to the record, and the noisy timer is not used
        dict(theta=0.05, model_used=Candidate.RECORD_FIT, fK=P1_K, ftheta=3.0, fa=20.0,
             fb=12.0),  # the closed form counts scans, but the record fit is tuned from
    ],
)
def test_tune_does_not_warn_what_is_not_counted_in_scans(fields):
    st = _sampling_state(**fields)
    assert scan(phase_tune, st, params(), 0.0) == Phase.IDLE
    # (a dead time of a few scans on these lags: the guard may detune, its own bit)
    assert st[0]["error_id"] == ErrorId.NONE and st[0]["warnings"] & ~WarningBit.DETUNED == 0


COARSE_MODELS = [
    (dict(theta=0.015, dead_time=0.015), 0.0015),  # 1.5 scans per dead time
    (dict(theta_source=THETA_CRITICAL_CAP, dead_time=0.01), 0.001),  # the timer's: 1 scan
    (dict(refined=0, refine_iter=30, period1_relay=0.1), 0.005),  # closed form, not refined
]


@pytest.mark.parametrize("fields, recommended", COARSE_MODELS)
def test_tune_without_the_record_fit_gives_no_model_at_a_too_coarse_sample_time(
        fields, recommended):
    st = _sampling_state(**fields)
    assert scan(phase_tune, st, params(record_fit=False), 0.0) == Phase.IDLE
    s = st[0]
    assert s["error_id"] == ErrorId.SAMPLE_TIME_TOO_COARSE
    assert s["warnings"] == 0
    assert s["recommended_sample_time"] == pytest.approx(recommended, rel=1e-9)


@pytest.mark.parametrize("fields, recommended", COARSE_MODELS)
def test_tune_from_a_model_checked_on_the_record_only_warns(fields, recommended):
    st = _sampling_state(**fields)
    assert scan(phase_tune, st, params(), 0.0) == Phase.IDLE
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    # a dead time of a few scans on these lags: the guard may detune (its own bit)
    assert s["warnings"] & ~WarningBit.DETUNED == WarningBit.SAMPLE_TIME_TOO_COARSE
    assert s["recommended_sample_time"] == pytest.approx(recommended, rel=1e-9)


def test_run_phase_dispatches_and_rejects_idle():
    tp = params(freeze_time=1.0)
    st = state(phase=Phase.FREEZE, step_sign=1.0)
    assert scan(run_phase, st, tp, 1.0) == Phase.FREEZE
    assert st[0]["y_sum"] == 1.0
    st = state(phase=Phase.IDLE)
    assert scan(run_phase, st, tp, 1.0) == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.PARAMETER_INVALID


# --- the short profile's transitions ------------------------------------------------------


def test_short_relay1_defers_the_second_experiment_after_two_agreeing_cycles():
    tp = params(profile="short")
    st = _cycle_state()
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, _sine_pv(), 50_000)
    assert nxt == Phase.COMPUTE  # no saturation relay; the fit decides on the second
    s = st[0]
    assert s["error_id"] == ErrorId.NONE
    # two full cycles after the first accepted crossing (at t = PERIOD): the second's
    # period and amplitude
    assert j * H <= 3.0 * PERIOD + 2.0 * H
    assert s["period1_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)
    assert s["amplitude1"] == pytest.approx(AMP, rel=1e-3)
    assert s["period1"] == s["period1_relay"]
    assert s["omega1"] == pytest.approx(2.0 * math.pi / s["period1"], rel=1e-14)
    # pending: the fit will use the record up to here (at least one block), w2 unknown
    assert s["second_skipped"] == 1 and s["oe_info"][OE_LIMIT] >= 1.0
    assert math.isnan(s["omega2"])
    # the paper profile on the same cycles measures longer and goes to the saturation relay
    st_paper = _cycle_state()
    nxt_paper, j_paper = drive(phase_relay1, Phase.RELAY1, st_paper, params(), _sine_pv(),
                               50_000)
    assert nxt_paper == Phase.SAT_RELAY1 and j_paper > j
    assert st_paper[0]["second_skipped"] == 0


def test_short_relay1_waits_while_the_cycles_disagree():
    # the period grows to 3 PERIOD a quarter into the third cycle: the second cycle
    # (2.5 PERIOD) disagrees with the first by more than SHORT_PERIOD_TOL, the third agrees
    # with the second
    tp = params(profile="short")
    st = _cycle_state()
    t_switch = 2.25 * PERIOD

    def pv(j):
        t = j * H
        if t < t_switch:
            return Y0 - AMP * math.sin(W * t)
        return Y0 - AMP * math.sin(W * t_switch + W / 3.0 * (t - t_switch))

    assert (2.5 - 1.0) / 2.5 > SHORT_PERIOD_TOL > (3.0 - 2.5) / 3.0
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, pv, 50_000)
    assert nxt == Phase.COMPUTE
    assert st[0]["period1_relay"] == pytest.approx((2.5 + 3.0) / 2.0 * PERIOD, rel=0.01)
    assert j * H == pytest.approx((2.0 + 2.5 + 3.0) * PERIOD, abs=2.0 * H)


def test_short_relay2_goes_to_compute_with_w2_from_the_relay():
    tp = params(profile="short")
    st = _cycle_state(integrator=0.0)
    nxt, j = drive(phase_relay2, Phase.RELAY2, st, tp, _integral_sine_pv(), 50_000)
    assert nxt == Phase.COMPUTE
    s = st[0]
    assert s["period2_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)
    assert s["period2"] == s["period2_relay"]
    assert s["omega2"] == pytest.approx(2.0 * math.pi / PERIOD, rel=1e-6)
    assert s["relay_out"] == 0.0
    assert j * H < 3.5 * PERIOD


def test_short_relay2_re_centres_an_offset_of_the_loop():
    # a pure dead time (K 2, 0.5 s) with the relay's centre 0.5 B off the loop's balance (as
    # relay 1 leaves it after re-centring on a transient's bias): the integrator holds the
    # mean error at 0, so the settled cycles carry the whole offset in the relay's mean
    # output; the centre takes it, and the cycles counted then are those of the balanced
    # loop, period 4 theta (without the re-centring: load_disturbance after two recounts)
    tp = params(profile="short")
    delay = 50
    st = _cycle_state(integrator=0.0, u_bias=0.5 * B, dead_time=delay * H,
                      period1_relay=2.0 * delay * H)
    u = []

    def pv(j):
        return Y0 + 2.0 * (u[j - 1 - delay] if j - 1 - delay >= 0 else 0.0)

    def each(j, st, pv_j):
        u.append(st[0]["u_bias"] + st[0]["relay_out"])

    nxt, j = drive(phase_relay2, Phase.RELAY2, st, tp, pv, 50_000, each)
    assert nxt == Phase.COMPUTE
    s = st[0]
    assert s["bias_recounts"] >= 1
    assert abs(s["u_bias"]) < 0.05 * B
    assert s["period2_relay"] == pytest.approx(4.0 * delay * H, rel=0.02)


def test_short_relay2_holds_its_first_switch_inside_the_ripple_band():
    # z = 0.01 sin(w t), inside the band of 0.02: the relay holds its output; without the
    # band it switches on z's sign
    tp = params(profile="short")
    pv = _integral_sine_pv(amplitude=0.01)
    for band, switches in ((0.02, False), (0.0, True)):
        st = _cycle_state(integrator=0.0, relay_out=B, ripple_band=band)
        outputs = set()
        for _ in range(int(3 * PERIOD / H)):
            scan(phase_relay2, st, tp, pv(int(st[0]["phase_scans"]) + 1))
            outputs.add(float(st[0]["relay_out"]))
        if switches:
            assert {B, -B} <= outputs and st[0]["ripple_band"] == 0.0
        else:
            assert outputs == {B} and st[0]["ripple_band"] == band


def test_short_gain_pretest_ends_on_the_extrapolated_final_value():
    y0, theta, tau, K = 1.0, 2.0, 4.0, 2.5
    kw = dict(steady_window=1.0, steady_tol=1e-4, pretest_timeout=3600.0)
    runs = {}
    for profile in ("short", "paper"):
        st = state(y0=y0, step_sign=1.0, plant_sign=1.0, relay_out=B, record_scans=1000,
                   step_scan=999)
        pv = _first_order_response(y0, K, B, theta, tau)
        nxt, j = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, params(profile=profile, **kw),
                       pv, 200_000)
        assert nxt == Phase.DEAD_TIME
        runs[profile] = (st[0], j)
    short, j_short = runs["short"]
    paper, j_paper = runs["paper"]
    assert short["pretest_predicted"] == 1 and paper["pretest_predicted"] == 0
    assert j_short < 0.75 * j_paper
    # an exponential's geometric extrapolation is exact
    assert short["K"] == pytest.approx(K, rel=1e-6)


def test_short_gain_pretest_does_not_extrapolate_noise():
    y0, theta, tau, K = 1.0, 2.0, 4.0, 2.5
    noise = white(200_000, 0.002, 3)
    st = state(y0=y0, step_sign=1.0, plant_sign=1.0, relay_out=B, record_scans=1000,
               step_scan=999, noise_std=0.002)
    pv = _first_order_response(y0, K, B, theta, tau, noise)
    nxt, _ = drive(phase_gain_pretest, Phase.GAIN_PRETEST, st, params(profile="short"), pv,
                   200_000)
    assert nxt == Phase.DEAD_TIME
    assert st[0]["pretest_predicted"] == 0


def test_dead_time_after_an_extrapolated_pretest_is_the_rising_step_delay():
    # the settling at the falling edge was extrapolated: the timer may fire on its error;
    # noise-free the delay of the rising step (response_scans - 1 scans) is the dead time
    st = _dead_time_state(pretest_predicted=1, response_scans=201)
    tp = params(profile="short")
    nxt, _, j_found, _ = _drive_dead_time(
        st, tp, lambda j: st[0]["edge_y"] - (1e-3 if j > 5 else 0.0))
    assert nxt == Phase.RELAY1
    assert j_found == 6  # the timer fired on the deviation; its reading is replaced
    assert st[0]["dead_time"] == pytest.approx(2.0, abs=1e-12)


# --- the short profile's deferred second experiment ---------------------------------------


def test_compute_without_the_second_experiment_fits_from_the_one_point_model():
    """Pending second experiment: the closed form through the -180 deg point alone, then the
    fit, the output back at u0."""
    tp = params(profile="short")
    st = state(K=P1_K, K_pretest=P1_K, plant_sign=1.0, step_sign=1.0, y0=Y0,
               dead_time=P1_THETA, omega1=P1_W1, Ku1=P1_KU, second_skipped=1,
               relay_out=-B)
    st[0]["oe_info"][OE_LIMIT] = 100.0
    assert scan(phase_compute, st, tp, Y0 - 0.01) == Phase.FIT
    s = st[0]
    assert (s["a"], s["b"]) == pytest.approx((20.0, 12.0), rel=1e-9)
    assert s["form"] == ModelForm.OVERDAMPED and s["refined"] == 0
    assert s["relay_out"] == 0.0


def _deferred_fit(spec, K, **fields):
    """The fit phase on the record of spec with the second experiment pending (the state
    ``fields`` over the defaults); returns the next phase and the state."""
    state_fields = dict(K=K, K_pretest=K, plant_sign=1.0, dead_time=0.9 * spec.delay,
                        form=ModelForm.NONE, omega1=0.4, Tm=math.nan, theta_c=math.nan,
                        second_skipped=1, amplitude1=0.05, period1_relay=16.0, period1=16.0,
                        Ku1=2.5)
    state_fields.update(fields)
    st = _oe_state((K, 0.0, 1.0, 1.0), 40000, spec=spec, **state_fields)
    s = st[0]
    s["oe_info"][OE_LIMIT] = s["oe_info"][OE_COUNT]
    tp = params(profile="short")
    nxt, j = drive(phase_fit, Phase.FIT, st, tp, lambda j: 0.0, 400)
    return nxt, s


def test_a_record_the_fit_explains_needs_no_second_experiment():
    nxt, s = _deferred_fit(PlantSpec.from_factored(P1_K, (10.0, 2.0), (), P1_THETA), P1_K)
    assert nxt == Phase.TUNE and s["error_id"] == ErrorId.NONE
    assert s["second_skipped"] == 1 and s["oe_info"][OE_LIMIT] == 0.0
    assert s["model_used"] == Candidate.RECORD_FIT
    assert (s["ftheta"], s["fa"], s["fb"]) == pytest.approx((P1_THETA, 20.0, 12.0), rel=1e-3)


def test_a_record_with_more_than_the_sopdt_form_runs_the_second_experiment():
    # three lags and a delay: the SOPDT fit leaves a residual far above the noise floor
    spec = PlantSpec.from_factored(P1_K, (10.0, 2.0, 1.0), (), 2.0)
    nxt, s = _deferred_fit(spec, P1_K)
    assert nxt == Phase.RELAY2 and s["error_id"] == ErrorId.NONE
    assert s["second_skipped"] == 0 and s["oe_info"][OE_LIMIT] == 0.0
    # the second experiment starts from the first's loop, as after a relay phase
    assert s["integrator"] == 0.0
    assert s["ripple_band"] == pytest.approx(0.05 * 16.0 / (2.0 * math.pi), rel=1e-12)
    assert math.isnan(s["phase_start"][Phase.FIT]) and math.isnan(s["phase_start"][Phase.COMPUTE])


def test_short_relay2_ends_when_its_cycles_converge_before_the_count():
    # with noise the short profile counts SHORT_CYCLES_NOISY cycles; the integrated error of
    # a clean sine converges sooner, and the phase then ends without a saturation relay
    tp = params(profile="short")
    st = _cycle_state(integrator=0.0, noise_std=1e-9)
    nxt, j = drive(phase_relay2, Phase.RELAY2, st, tp, _integral_sine_pv(), 50_000)
    assert nxt == Phase.COMPUTE
    assert st[0]["cycle"][CY_N] < SHORT_CYCLES_NOISY
    assert st[0]["period2"] == pytest.approx(PERIOD, abs=1e-3 * H)


def _settling_cycles(j):
    """Phase of a cycle whose frequency settles from 1.3 W to W over 3 periods (a relay
    loop's transient), and its rate [rad/s]."""
    t, tau = j * H, 3.0 * PERIOD
    return W * (t + 0.3 * tau * (1.0 - math.exp(-t / tau))), W * (1.0 + 0.3 * math.exp(-t / tau))


def test_short_noisy_relay2_ends_after_fewer_settling_cycles_than_relay1():
    # cycles still settling: relay1, whose cycles the fit reads for the dead time, measures
    # SHORT_CYCLES_NOISY of them; relay2, whose low-frequency point the record fit takes from
    # the whole record, ends at SHORT_CYCLES_RELAY2_NOISY, two cycles sooner (each a few %
    # shorter than PERIOD, still settling)
    tp = params(profile="short")
    st1 = _cycle_state(noise_std=1e-9)
    nxt1, j1 = drive(phase_relay1, Phase.RELAY1, st1, tp,
                     lambda j: Y0 - AMP * math.sin(_settling_cycles(j)[0]), 50_000)
    st2 = _cycle_state(integrator=0.0, noise_std=1e-9)
    def pv2(j):
        phase, rate = _settling_cycles(j)
        return Y0 - AMP * rate * math.cos(phase)  # its integral about AMP sin(phase)

    nxt2, j2 = drive(phase_relay2, Phase.RELAY2, st2, tp, pv2, 50_000)
    assert nxt1 == nxt2 == Phase.COMPUTE
    cycles = SHORT_CYCLES_NOISY - SHORT_CYCLES_RELAY2_NOISY
    assert cycles == 2 and 0.9 * cycles * PERIOD < (j1 - j2) * H < cycles * PERIOD


def _on_the_sampling(j):
    """pv of a loop that cycles on the sampling: the error changes sign every scan."""
    return Y0 - AMP * (1.0 if j % 2 else -1.0)


def test_relay1_cycling_on_the_sampling_is_a_too_coarse_sample_time():
    # a period of two scans (the relay switches every scan): no -180 deg point to measure;
    # the pretest's settling was not resolved (no decay rate seen), so no delay is tried
    tp = params(profile="short")
    st = _cycle_state()
    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp, _on_the_sampling, 5_000)
    assert nxt == Phase.IDLE
    assert st[0]["error_id"] == ErrorId.SAMPLE_TIME_TOO_COARSE
    assert st[0]["recommended_sample_time"] < H
    assert st[0]["relay_delay"] == 0 and not st[0]["warnings"] & WarningBit.RELAY_DELAYED


@pytest.mark.parametrize("tau_scans, delayed", [(SCANS_PER_PERIOD, True),
                                                (0.9 * SCANS_PER_PERIOD, False)])
def test_relay1_cycling_on_the_sampling_after_a_resolved_pretest_starts_again_delayed(
        tau_scans, delayed):
    # a pretest settling with a time constant of SCANS_PER_PERIOD scans resolves the process:
    # the missing -180 deg point is the process's own, and relay1 starts again, its input
    # delayed by RELAY_DELAY_SCANS (a delay the closed form takes out with the filter's); a
    # loop that cycles on the sampling even so is a too coarse sample time
    tp = params(profile="short", relay_hysteresis=0.0)
    # a re-centring the sampling's biased cycles caused is undone with the delay
    st = _cycle_state(edge_rate=1.0 / (tau_scans * H), u_bias=0.3 * B, disturbance_retries=1)
    seen = {}

    def each(j, st, pv):
        s = st[0]
        seen[j] = (Y0 - pv, s["relay_out"], s["relay_delay"])
        if s["relay_delay"] > 0:
            seen.setdefault("since", j)

    nxt, _ = drive(phase_relay1, Phase.RELAY1, st, tp, _on_the_sampling, 5_000, each)
    s = st[0]
    assert nxt == Phase.IDLE and s["error_id"] == ErrorId.SAMPLE_TIME_TOO_COARSE
    if not delayed:
        assert s["relay_delay"] == 0 and s["filter_delay"] == 0.0
        assert s["u_bias"] == 0.3 * B and s["disturbance_retries"] == 1
        return
    assert s["u_bias"] == 0.0 and s["disturbance_retries"] == 0
    assert s["relay_delay"] == RELAY_DELAY_SCANS
    assert s["filter_delay"] == pytest.approx(RELAY_DELAY_SCANS * H, rel=1e-12)
    assert s["warnings"] & WarningBit.RELAY_DELAYED
    # from then on the relay acts on the error of RELAY_DELAY_SCANS scans before: it holds
    # its output while the delay line fills, then follows the delayed error until the
    # cycles of two scans end the test
    j0 = seen["since"]
    last = max(k for k in seen if k != "since")
    assert {seen[j][1] for j in range(j0, j0 + RELAY_DELAY_SCANS + 1)} == {seen[j0][1]}
    assert last >= j0 + RELAY_DELAY_SCANS + 1
    for j in range(j0 + RELAY_DELAY_SCANS + 1, last + 1):
        error = seen[j - RELAY_DELAY_SCANS][0]
        assert seen[j][1] == (B if error > 0.0 else -B)


@pytest.mark.parametrize("pretest_scans, delayed", [(RESOLVED_PRETEST_SCANS, True),
                                                    (0.9 * RESOLVED_PRETEST_SCANS, False)])
def test_with_noise_a_long_pretest_resolves_the_process_for_the_relays_delay(
        pretest_scans, delayed):
    # a noisy pretest's settled tail shows no decay rate: its length tells instead
    tp = params(profile="short", relay_hysteresis=0.0)
    st = _cycle_state(noise_std=1e-6, pretest_duration=pretest_scans * H)
    drive(phase_relay1, Phase.RELAY1, st, tp, _on_the_sampling, 5_000)
    assert st[0]["relay_delay"] == (RELAY_DELAY_SCANS if delayed else 0)


def _integrated_on_the_sampling(j):
    """pv whose integrated error changes sign every scan (+-AMP H)."""
    return Y0 - (AMP if j == 1 else 2.0 * AMP * (1.0 if j % 2 else -1.0))


@pytest.mark.parametrize("relay1_delayed", [True, False])
def test_relay2_cycling_on_the_sampling_is_delayed_only_after_relay1_was(relay1_delayed):
    tp = params(profile="short")
    delay = RELAY_DELAY_SCANS if relay1_delayed else 0
    st = _cycle_state(integrator=0.0, relay_delay=delay, filter_delay=delay * H)
    seen = []
    nxt, j = drive(phase_relay2, Phase.RELAY2, st, tp, _integrated_on_the_sampling, 5_000,
                   lambda j, st, pv: seen.append(st[0]["relay2_delay"]))
    s = st[0]
    assert nxt != Phase.RELAY2
    if relay1_delayed:  # from the end of relay2's first cycle of fewer than 4 scans
        assert seen.index(delay) <= 2 * MIN_PERIOD_SCANS
    assert s["relay2_delay"] == delay
    assert s["second_delay"] == pytest.approx(delay * H, rel=1e-12)
    assert s["filter_delay"] == pytest.approx(delay * H, rel=1e-12)  # relay1's, unchanged


def test_cycles_in_the_noise_need_the_second_experiment():
    # the record of plant 1 is explained, but relay1's cycles were smaller than
    # SKIP_CYCLE_NOISE times the pv noise: their shape pins no dead time
    spec = PlantSpec.from_factored(P1_K, (10.0, 2.0), (), P1_THETA)
    nxt, s = _deferred_fit(spec, P1_K, dead_time=P1_THETA, noise_std=0.006)
    assert nxt == Phase.RELAY2 and s["second_skipped"] == 0


def test_short_noisy_relay1_ends_after_its_cycle_count():
    # with noise the phase measures SHORT_CYCLES_NOISY cycles, the first a transient, even
    # when they agree from the second on (noise-free two would do)
    tp = params(profile="short")
    st = _cycle_state(noise_std=1e-9)
    nxt, j = drive(phase_relay1, Phase.RELAY1, st, tp, _sine_pv(), 50_000)
    assert nxt == Phase.COMPUTE
    # the first accepted crossing at t = PERIOD, then SHORT_CYCLES_NOISY full cycles
    assert SHORT_CYCLES_NOISY * PERIOD < j * H <= (1 + SHORT_CYCLES_NOISY) * PERIOD + 2 * H
    assert st[0]["period1_relay"] == pytest.approx(PERIOD, abs=1e-3 * H)
