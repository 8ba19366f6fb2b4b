"""The output-error record fit: recorder, model response, projection and LM steps."""

import math

import numpy as np
import pytest

from autotuner import oe_fit as F
from plant_sim.kernel import advance, output
from plant_sim.model import PlantSpec, discretize


def _recorder():
    info = np.zeros(F.OE_INFO_SLOTS)
    F.oe_record_reset(info)
    return np.zeros(F.OE_BLOCKS), np.zeros(F.OE_BLOCKS), info


def _experiment(plant, h, n, B=1.0, noise=0.0, drift=0.0, seed=0):
    """A step of B for n/4 scans, back for n/4, then an ideal relay on pv: the record the
    block would keep (output relative to u0, pv), from the plant at rest at u = 50."""
    dp = discretize(plant, h)
    st = dp.new_state(50.0)
    y0 = output(dp, st)
    rng = np.random.default_rng(seed)
    ub, yb, info = _recorder()
    sign = math.copysign(1.0, plant.num[-1] / plant.den[-1])
    for k in range(n):
        y = output(dp, st) + noise * rng.standard_normal() + drift * k * h
        if k < n // 4:
            rel = B
        elif k < n // 2:
            rel = 0.0
        else:
            rel = B if sign * (y0 - y) > 0.0 else -B
        F.oe_record_sample(ub, yb, info, rel, y)
        advance(dp, st, 50.0 + rel)
    return ub, yb, info


def _fit(rec, h, theta, a, b, drift=False, gain=math.nan, max_iter=200, gain_model=False,
         zero=F.ZERO_LAG_LEAD):
    ub, yb, info = rec
    fit = np.zeros(F.FIT_SLOTS)
    assert F.oe_fit_start(fit, theta, a, b, ub, yb, info, h, drift, gain, 0.0,
                          gain_model, 0.0, zero) == 1
    for _ in range(max_iter + 1):
        if F.oe_fit_step(fit, ub, yb, info, h, drift, gain, max_iter) == 1:
            break
    return fit


def _sopdt_start(plant, h, theta):
    """(record, SOPDT fit, its (theta, a, b)): the record of _experiment and the SOPDT fit
    of it from (theta, 5, 6), the start the gain model is fitted from."""
    rec = _experiment(plant, h, 2 * F.OE_BLOCKS)
    sopdt = _fit(rec, h, theta, 5.0, 6.0)
    return rec, sopdt, (sopdt[F.FIT_THETA], math.exp(sopdt[F.FIT_LNA]),
                        math.exp(sopdt[F.FIT_LNB]))


def test_recorder_keeps_block_means_through_merges():
    ub, yb, info = _recorder()
    rng = np.random.default_rng(3)
    u = rng.normal(size=3 * F.OE_BLOCKS + 5)
    for x in u:
        F.oe_record_sample(ub, yb, info, x, 2.0 * x)
    decim = int(info[F.OE_DECIM])
    n = int(info[F.OE_COUNT])
    assert decim == 4 and n == u.shape[0] // decim
    expected = u[: n * decim].reshape(n, decim).mean(axis=1)
    np.testing.assert_allclose(ub[:n], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(yb[:n], 2.0 * expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("theta", [0.0, 0.37, 2.0])
def test_response_is_the_exact_delayed_step_response(theta):
    """Unit step at t = 0 held for all blocks: x(t) = 1 - (T1 e^{-t/T1} - T2 e^{-t/T2})/(T1-T2)
    at t_j - theta, for a fractional or whole delay and a block centre offset."""
    t1, t2 = 3.0, 0.5
    a, b = t1 * t2, t1 + t2
    dt, centre, n = 0.2, 0.05, 200
    x = np.empty(n)
    F.oe_response(theta, a, b, dt, centre, np.ones(n), n, x)
    t = np.arange(n) * dt + centre - theta
    exact = np.where(t > 0, 1.0 - (t1 * np.exp(-t / t1) - t2 * np.exp(-t / t2)) / (t1 - t2), 0.0)
    np.testing.assert_allclose(x, exact, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("c", "d", "e"), [
    (0.0, 0.0, 0.0),  # the SOPDT alone
    (0.0, 0.5, 0.0),  # a lag
    (2.0, 0.5, 0.0),  # a lag-lead
    (-0.4, 1.5, 0.0),  # a right-half-plane zero
    (4.0, 1e-3, 0.0),  # a zero far beyond a vanishing lag: nearly (4 s + 1) alone
    (2.0, 0.5, 0.3),  # with the further lag
])
def test_gain_model_response_is_the_exact_response_to_a_held_input(c, d, e):
    """The gain model e^{-theta s} (c s + 1)/((a s^2 + b s + 1)(d s + 1)(e s + 1)) driven by
    a relay-like input held over each block, at the block centres t_j - theta: scipy's
    zero-order-hold simulation of the same transfer function on a grid 20 times finer."""
    from scipy import signal

    a, b, theta, dt, centre, n, fine = 3.0 * 0.5, 3.5, 0.37, 0.2, 0.05, 150, 20
    rng = np.random.default_rng(1)
    u = np.repeat(rng.choice([-1.0, 1.0], size=n // 3), 3)[:n]  # switches every 3 blocks
    x = np.empty(n)
    F.gain_model_response(theta, a, b, c, d, e, dt, centre, u, n, x)
    num = np.array([c, 1.0] if c != 0.0 else [1.0])
    den = np.polymul(np.polymul([a, b, 1.0], [d, 1.0]), [e, 1.0])
    den = np.trim_zeros(den, "f")
    u_fine = np.repeat(u, fine)
    t_fine = np.arange(n * fine) * (dt / fine)
    _, y_fine, _ = signal.lsim((num, den), u_fine, t_fine, interp=False)
    shift = round((centre - theta) / (dt / fine))  # t_j - theta on the fine grid
    idx = np.arange(n) * fine + shift
    exact = np.where(idx >= 0, y_fine[np.clip(idx, 0, None)], 0.0)
    np.testing.assert_allclose(x, exact, rtol=0, atol=1e-9 * max(1.0, c / max(d, 1e-12)))


def test_the_gain_model_finds_the_gain_of_a_third_order_process():
    """Three lags 4, 1.5 and 0.8 s behind 0.5 s: the SOPDT fit's free gain trades the static
    gain for the shape of the transients; the gain model's is exact, and it lowers the
    residual far below the SOPDT's."""
    plant = PlantSpec.from_factored(2.0, (4.0, 1.5, 0.8), (), 0.5)
    h = 0.02
    rec, sopdt, start = _sopdt_start(plant, h, 1.0)
    model = _fit(rec, h, *start, gain_model=True)
    sopdt_error, model_error = (abs(f[F.FIT_K] / 2.0 - 1.0) for f in (sopdt, model))
    assert sopdt_error > 5e-4
    assert model_error < 1e-5
    assert model[F.FIT_SSE] < 0.01 * sopdt[F.FIT_SSE]
    assert F.oe_free_gain_sse(*start, *rec, h, False) == pytest.approx(sopdt[F.FIT_SSE])


def test_the_right_half_plane_start_finds_the_gain_behind_a_non_minimum_phase_zero():
    """Lags 4, 1.5 and 0.8 s, a zero (1 - 2 s) and 0.5 s: the SOPDT fit takes the zero for
    dead time; from there the gain model's first start (a zero in the left half plane) ends
    in a lead-lag that misses the gain, the second (the zero in the right half plane, the
    dead time lowered) reaches the zero: a lower residual and the gain to 1e-4."""
    plant = PlantSpec.from_factored(2.0, (4.0, 1.5, 0.8), (-2.0,), 0.5)
    h = 0.02
    rec, _, start = _sopdt_start(plant, h, 2.0)
    lhp = _fit(rec, h, *start, gain_model=True)
    rhp = _fit(rec, h, *start, gain_model=True, zero=F.ZERO_RHP)
    c, _ = F.gain_model_lead_lag(rhp)
    assert c < 0.0
    assert rhp[F.FIT_THETA] < start[0]
    assert rhp[F.FIT_SSE] < 0.5 * lhp[F.FIT_SSE]
    assert abs(rhp[F.FIT_K] / 2.0 - 1.0) < 1e-4 < abs(lhp[F.FIT_K] / 2.0 - 1.0)


def test_the_lead_start_finds_a_zero_beyond_the_lags():
    """Lags 4 and 1.5 s, a zero (1 + 6 s) and 0.5 s: the SOPDT fit takes the lead for a
    shorter lag; the gain model's first start (a zero below its lag) cannot cross to a lead
    (at c = d the lead-lag vanishes, and its slope in d with it) and misses the gain by 1 %;
    the third, noise-free (a zero beyond a lag slower than the fit's), reaches the process."""
    plant = PlantSpec.from_factored(2.0, (4.0, 1.5), (6.0,), 0.5)
    h = 0.02
    rec, _, start = _sopdt_start(plant, h, 1.0)
    lag_lead = _fit(rec, h, *start, gain_model=True)
    lead = _fit(rec, h, *start, gain_model=True, zero=F.ZERO_SLOW_LEAD)
    c, d = F.gain_model_lead_lag(lead)
    assert c > d
    assert lead[F.FIT_SSE] < 0.05 * lag_lead[F.FIT_SSE]
    assert abs(lead[F.FIT_K] / 2.0 - 1.0) < 1e-4 < 1e-3 < abs(lag_lead[F.FIT_K] / 2.0 - 1.0)


@pytest.mark.parametrize(("theta", "c", "d", "e"),
                         [(0.4, 0.6, 0.9, 0.0), (0.0, -0.5, 0.3, 0.0), (0.2, -0.5, 0.3, 0.7)])
def test_gain_model_step_is_the_models_unit_step_response(theta, c, d, e):
    from scipy import signal

    a, b = 2.0, 3.0
    fit = np.zeros(F.FIT_SLOTS)
    fit[F.FIT_THETA], fit[F.FIT_LNA], fit[F.FIT_LNB] = theta, math.log(a), math.log(b)
    fit[F.FIT_LND], fit[F.FIT_LEAD], fit[F.FIT_NP] = math.log(d), c / d, 5.0
    if e > 0.0:
        fit[F.FIT_LNE], fit[F.FIT_NP] = math.log(e), 6.0
    ub, yb, info = np.zeros(F.STEP_BLOCKS), np.zeros(F.STEP_BLOCKS), np.zeros(F.OE_INFO_SLOTS)
    dt = F.gain_model_step(fit, ub, yb, info)
    tar = theta + b + d + e - c
    assert dt == pytest.approx(F.STEP_HORIZON * tar / F.STEP_BLOCKS)
    assert info[F.OE_COUNT] == F.STEP_BLOCKS and info[F.OE_DECIM] == 1.0
    assert info[F.OE_AT_REST] == 1.0
    t = np.arange(F.STEP_BLOCKS) * dt
    model = signal.lti([c, 1.0], np.polymul(np.polymul([a, b, 1.0], [d, 1.0]), [e, 1.0]))
    fine = np.linspace(0.0, t[-1], 40 * F.STEP_BLOCKS)
    _, y = signal.step(model, T=fine)
    # (exact at the blocks: what is left is the reference's interpolation on its own grid)
    np.testing.assert_allclose(yb, np.interp(t - theta, fine, y, left=0.0), rtol=0, atol=1e-6)
    fit[F.FIT_LEAD] = (theta + b + d + e + 1.0) / d  # a lead beyond the lags: no Tar
    assert F.gain_model_step(fit, ub, yb, info) == 0.0


def test_the_further_lag_gives_the_gain_of_a_fourth_order_process():
    """Four lags 4, 2, 2 and 1 s behind 0.5 s: the gain model (one lag beyond the SOPDT)
    still trades the gain for the shape; refitted with its further lag from there it has
    the process's form: the gain to 1e-5 and a residual far below the gain model's."""
    plant = PlantSpec.from_factored(2.0, (4.0, 2.0, 2.0, 1.0), (), 0.5)
    h = 0.02
    rec, _, start = _sopdt_start(plant, h, 1.0)
    five = _fit(rec, h, *start, gain_model=True)
    six = five.copy()
    assert F.oe_fit_add_lag(six, *rec, h, False, math.nan) == 1
    assert six[F.FIT_NP] == 6.0 and six[F.FIT_DONE] == 0.0
    assert F.gain_model_further_lag(six) == pytest.approx(
        F.GAIN_MODEL_EXTRA_LAG * F.gain_model_lead_lag(five)[1])
    while F.oe_fit_step(six, *rec, h, False, math.nan, 200) == 0:
        pass
    assert abs(five[F.FIT_K] / 2.0 - 1.0) > 2e-4
    assert abs(six[F.FIT_K] / 2.0 - 1.0) < 1e-5
    assert six[F.FIT_SSE] < 0.01 * five[F.FIT_SSE]
    assert F.oe_fit_add_lag(six, *rec, h, False, math.nan) == 0  # only once


def test_a_residual_tolerance_ends_the_fit_at_the_first_step_below_it():
    plant = PlantSpec.from_factored(2.0, (10.0, 2.0), (), 3.0)
    h = 0.05
    ub, yb, info = _experiment(plant, h, 2 * F.OE_BLOCKS)
    steps = {}
    for tol in (0.0, 1e6):
        fit = np.zeros(F.FIT_SLOTS)
        F.oe_fit_start(fit, 3.5, 15.0, 14.0, ub, yb, info, h, False, math.nan, 0.0, False, tol)
        while F.oe_fit_step(fit, ub, yb, info, h, False, math.nan, 200) == 0:
            pass
        steps[tol] = fit[F.FIT_ITER]
    assert steps[1e6] < steps[0.0]  # (the first step lowers the residual by less than 1e6)


def test_the_gain_model_of_an_sopdt_record_keeps_its_gain():
    plant = PlantSpec.from_factored(2.0, (10.0, 2.0), (), 3.0)
    rec = _experiment(plant, 0.05, 2 * F.OE_BLOCKS)
    model = _fit(rec, 0.05, 3.0, 20.0, 12.0, gain_model=True)
    assert model[F.FIT_K] == pytest.approx(2.0, rel=1e-4)


@pytest.mark.parametrize(
    ("K", "lags", "delay", "h"),
    [(2.0, (10.0, 2.0), 3.0, 0.05), (-1.5, (4.0, 0.7), 0.9, 0.02), (0.3, (5.0, 5.0), 0.5, 0.05)],
)
def test_fit_recovers_an_sopdt_plant_from_a_perturbed_start(K, lags, delay, h):
    plant = PlantSpec.from_factored(K, lags, (), delay)
    rec = _experiment(plant, h, 2 * F.OE_BLOCKS)  # two scans per block
    a, b = lags[0] * lags[1], lags[0] + lags[1]
    fit = _fit(rec, h, 1.4 * delay + 0.1, 0.6 * a, 1.3 * b)
    assert fit[F.FIT_THETA] == pytest.approx(delay, abs=0.01 * delay + 0.2 * h)
    assert math.exp(fit[F.FIT_LNA]) == pytest.approx(a, rel=0.01)
    assert math.exp(fit[F.FIT_LNB]) == pytest.approx(b, rel=0.005)
    assert fit[F.FIT_K] == pytest.approx(K, rel=1e-3)
    assert F.fit_percent(fit[F.FIT_SSE], fit[F.FIT_SST]) > 99.5


def test_a_held_gain_is_kept_and_the_dynamics_still_fit():
    plant = PlantSpec.from_factored(2.0, (10.0, 2.0), (), 3.0)
    rec = _experiment(plant, 0.05, 2 * F.OE_BLOCKS)
    fit = _fit(rec, 0.05, 3.5, 15.0, 14.0, gain=2.0)
    assert fit[F.FIT_K] == 2.0
    assert math.exp(fit[F.FIT_LNB]) == pytest.approx(12.0, rel=0.005)
    assert F.oe_model_sse(2.0, 3.0, 20.0, 12.0, *rec, 0.05, False) < 1e-3 * F.oe_model_sse(
        1.9, 3.0, 20.0, 12.0, *rec, 0.05, False)


def test_first_order_plant_gives_a_vanishing_second_lag():
    plant = PlantSpec.from_factored(1.0, (1.0,), (), 1.0)
    rec = _experiment(plant, 0.01, 8 * F.OE_BLOCKS // 2)
    fit = _fit(rec, 0.01, 1.3, 0.2, 1.5)
    a, b = math.exp(fit[F.FIT_LNA]), math.exp(fit[F.FIT_LNB])
    t2 = 0.5 * (b - math.sqrt(b * b - 4.0 * a))
    block = rec[2][F.OE_DECIM] * 0.01
    assert t2 < block  # below the record's resolution
    assert b - t2 == pytest.approx(1.0, rel=0.01)  # T1
    assert fit[F.FIT_THETA] + t2 == pytest.approx(1.0, abs=0.01)


def test_drift_is_fitted_only_when_asked_and_then_removed():
    plant = PlantSpec.from_factored(2.0, (10.0, 2.0), (), 3.0)
    rate = 2e-3  # pv units per s
    rec = _experiment(plant, 0.05, 2 * F.OE_BLOCKS, drift=rate)
    start = (3.5, 15.0, 14.0)
    with_drift = _fit(rec, 0.05, *start, drift=True)
    without = _fit(rec, 0.05, *start, drift=False)
    assert with_drift[F.FIT_RATE] == pytest.approx(rate, rel=0.01)
    assert without[F.FIT_RATE] == 0.0
    assert with_drift[F.FIT_SSE] < 1e-3 * without[F.FIT_SSE]
    assert math.exp(with_drift[F.FIT_LNB]) == pytest.approx(12.0, rel=0.01)


def test_noise_leaves_the_fit_unbiased():
    plant = PlantSpec.from_factored(2.0, (10.0, 2.0), (), 3.0)
    rec = _experiment(plant, 0.05, 2 * F.OE_BLOCKS, noise=0.02, seed=5)  # 1 % of |K B|
    fit = _fit(rec, 0.05, 3.5, 15.0, 14.0)
    assert math.exp(fit[F.FIT_LNB]) == pytest.approx(12.0, rel=0.02)
    assert fit[F.FIT_K] == pytest.approx(2.0, rel=0.005)


def test_a_short_record_or_bad_start_is_refused():
    ub, yb, info = _recorder()
    for _ in range(F.MIN_BLOCKS - 1):
        F.oe_record_sample(ub, yb, info, 1.0, 1.0)
    fit = np.zeros(F.FIT_SLOTS)
    assert F.oe_fit_start(fit, 1.0, 1.0, 2.0, ub, yb, info, 0.1, False, math.nan) == 0
    assert fit[F.FIT_DONE] == 1.0 and fit[F.FIT_SSE] == math.inf
    rec = _experiment(PlantSpec.from_factored(1.0, (1.0, 0.5), (), 0.2), 0.01, 4000)
    assert F.oe_fit_start(fit, 0.2, -1.0, 2.0, *rec, 0.01, False, math.nan) == 0


def test_fit_percent():
    assert F.fit_percent(0.0, 4.0) == 100.0
    assert F.fit_percent(1.0, 4.0) == 50.0
    assert math.isnan(F.fit_percent(1.0, 0.0))


def test_a_limit_fits_the_record_before_it_and_survives_a_merge():
    """With OE_LIMIT set the fit sees only the blocks before it, whatever is recorded after
    (the block records on while a decision is fitted); a merge halves the limit with the
    blocks."""
    plant = PlantSpec.from_factored(2.0, (10.0, 2.0), (), 3.0)
    h = 0.05
    ub, yb, info = _experiment(plant, h, F.OE_BLOCKS // 2)
    clean = _fit((ub.copy(), yb.copy(), info.copy()), h, 3.5, 15.0, 14.0)
    n = int(info[F.OE_COUNT])
    info[F.OE_LIMIT] = n
    assert F.fit_blocks(info) == n
    for _ in range(n // 2):  # junk after the limit
        F.oe_record_sample(ub, yb, info, 7.0, -40.0)
    assert int(info[F.OE_COUNT]) > n and F.fit_blocks(info) == n
    limited = _fit((ub, yb, info), h, 3.5, 15.0, 14.0)
    np.testing.assert_array_equal(limited[: F.FIT_SST + 1], clean[: F.FIT_SST + 1])
    while info[F.OE_DECIM] == 1.0:  # fill up to a merge
        F.oe_record_sample(ub, yb, info, 7.0, -40.0)
    assert info[F.OE_DECIM] == 2.0 and info[F.OE_LIMIT] == n // 2
    info[F.OE_LIMIT] = 0.0
    assert F.fit_blocks(info) == int(info[F.OE_COUNT])


def test_the_fit_of_a_step_from_rest_fits_no_offset():
    """The gain model's step starts from rest at 0: an SOPDT's residual on it is that of its
    own unit step, not of the step shifted by a fitted offset (which would trade the
    response's start and end for its middle)."""
    fit = np.zeros(F.FIT_SLOTS)
    fit[F.FIT_THETA], fit[F.FIT_LNA], fit[F.FIT_LNB] = 0.2, math.log(0.5), math.log(2.0)
    fit[F.FIT_LND], fit[F.FIT_LEAD], fit[F.FIT_NP] = math.log(1.0), 2.5, 5.0
    ub, yb, info = np.zeros(F.STEP_BLOCKS), np.zeros(F.STEP_BLOCKS), np.zeros(F.OE_INFO_SLOTS)
    dt = F.gain_model_step(fit, ub, yb, info)
    x, r = np.empty(F.STEP_BLOCKS), np.empty(F.STEP_BLOCKS)
    sse, K, y0, _ = F.oe_residual(0.0, 0.2, 1.5, ub, yb, info, dt, False, 1.0, x, r, 0.0, 1.0)
    assert K == 1.0 and y0 == 0.0
    assert sse == pytest.approx(float(np.sum((yb - x) ** 2)), rel=1e-12)
    shifted = yb - x - np.mean(yb - x)
    assert sse > 1.5 * float(np.sum(shifted ** 2))  # an offset would have hidden a share


def _lead_step():
    """The gain model's step of e^{-0.2 s} (2.5 s + 1) / ((0.5 s^2 + 2 s + 1)(s + 1)) with
    room for the weights behind it: (ubuf, ybuf, info, block length [s])."""
    fit = np.zeros(F.FIT_SLOTS)
    fit[F.FIT_THETA], fit[F.FIT_LNA], fit[F.FIT_LNB] = 0.2, math.log(0.5), math.log(2.0)
    fit[F.FIT_LND], fit[F.FIT_LEAD], fit[F.FIT_NP] = math.log(1.0), 2.5, 5.0
    ub, yb = np.zeros(F.STEP_BLOCKS), np.zeros(2 * F.STEP_BLOCKS)
    info = np.zeros(F.OE_INFO_SLOTS)
    return ub, yb, info, F.gain_model_step(fit, ub, yb, info)


def test_the_reweighting_gives_the_index_norm_and_weights_of_a_step_model():
    ub, yb, info, dt = _lead_step()
    n = F.STEP_BLOCKS
    norm = F.step_index_reweight(0.1, 0.3, 1.8, 1.02, ub, yb, info, dt)
    x = np.empty(n)
    F.oe_response(0.1, 0.3, 1.8, dt, 0.0, ub, n, x)
    r = np.abs(yb[:n] - 1.02 * x)
    assert norm == pytest.approx(float(np.sum(r)), rel=1e-12)
    assert info[F.OE_WEIGHTS] == n
    np.testing.assert_allclose(yb[n:], 1.0 / np.maximum(r, F.STEP_L1_FLOOR * np.max(yb[:n])))
    # weighted, the gain is the weighted least-squares one and the residual scaled
    xr, rr = np.empty(n), np.empty(n)
    sse, K, _, _ = F.oe_residual(0.1, 0.3, 1.8, ub, yb, info, dt, False, math.nan, xr, rr,
                                 0.0, 1.0)
    w = yb[n:]
    assert K == pytest.approx(float(np.sum(w * x * yb[:n]) / np.sum(w * x * x)), rel=1e-12)
    assert sse == pytest.approx(float(np.sum(w * (yb[:n] - K * x) ** 2)), rel=1e-12)


def test_reweighted_rounds_reach_the_least_index_norm_of_a_step():
    """Rounds of the reweighted fit, gain free, from the least-squares fit with the gain held
    at 1, end at the SOPDT with the least sum of |error| on the step (a direct minimisation
    of it), below that of the least-squares fit."""
    from scipy.optimize import minimize

    ub, yb, info, dt = _lead_step()
    n = F.STEP_BLOCKS
    held = np.zeros(F.FIT_SLOTS)
    F.oe_fit_start(held, 0.2, 0.5, 3.0, ub, yb, info, dt, False, 1.0)
    while F.oe_fit_step(held, ub, yb, info, dt, False, 1.0, 200) == 0:
        pass
    p = (held[F.FIT_THETA], math.exp(held[F.FIT_LNA]), math.exp(held[F.FIT_LNB]), 1.0)
    norms = [F.step_index_reweight(*p, ub, yb, info, dt)]
    fit = np.zeros(F.FIT_SLOTS)
    for _ in range(12):
        F.oe_fit_start(fit, *p[:3], ub, yb, info, dt, False, math.nan)
        while F.oe_fit_step(fit, ub, yb, info, dt, False, math.nan, 200) == 0:
            pass
        p = (fit[F.FIT_THETA], math.exp(fit[F.FIT_LNA]), math.exp(fit[F.FIT_LNB]), fit[F.FIT_K])
        norms.append(F.step_index_reweight(*p, ub, yb, info, dt))
    assert all(b <= a * (1.0 + 1e-9) for a, b in zip(norms, norms[1:], strict=False))
    assert norms[-1] < 0.8 * norms[0]

    x = np.empty(n)

    def l1(q):
        theta, lna, lnb, k = q
        if theta < 0.0:
            return math.inf
        F.oe_response(theta, math.exp(lna), math.exp(lnb), dt, 0.0, ub, n, x)
        return float(np.sum(np.abs(yb[:n] - k * x)))

    best = minimize(l1, (p[0], math.log(p[1]), math.log(p[2]), p[3]), method="Nelder-Mead",
                    options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 20000}).fun
    assert norms[-1] == pytest.approx(best, rel=0.01)
