"""plant_sim.reference: the index I_ar, the best SOPDT fit and the ultimate period."""

import math

import numpy as np
import pytest

from plant_sim.model import PlantSpec
from plant_sim.quality import sampled_step_response, sopdt
from plant_sim.reference import (
    ar_index,
    ar_reference,
    best_sopdt,
    phase_crossover,
    ultimate_period,
)
from plant_sim.reference import sopdt_step as step

PLANT1 = PlantSpec((2.0,), (20.0, 12.0, 1.0), 3.0)  # 2 e^-3s / ((10s+1)(2s+1)), Tar 15 s


def test_exact_model_has_zero_index():
    ref = ar_reference(PLANT1)
    assert ar_index(ref, 2.0, 3.0, 20.0, 12.0) < 1e-9
    fo = PlantSpec((-0.5,), (4.0, 1.0), 0.2)
    assert ar_index(ar_reference(fo), -0.5, 0.2, 0.0, 4.0) < 1e-9
    assert math.isnan(ar_index(ref, None, 3.0, 20.0, 12.0))
    assert math.isnan(ar_index(ref, 2.0, 3.0, 20.0, -1.0))


def test_index_of_a_shifted_dead_time_is_the_shift_over_tar():
    """A monotone response shifted by d: int |y(t) - y(t - d)| dt = K d, so I_ar = d / Tar,
    for either sign of K."""
    for k in (3.0, -0.02):
        p = PlantSpec((k,), (20.0, 12.0, 1.0), 3.0)
        ref = ar_reference(p)
        assert ar_index(ref, k, 3.5, 20.0, 12.0) == pytest.approx(0.5 / 15.0, rel=1e-4)


def test_index_is_scale_free():
    """The same shape at another gain and time scale gives the same I_ar."""
    i1 = ar_index(ar_reference(PLANT1), 2.0, 2.5, 25.0, 12.0)
    c = 0.01
    p = PlantSpec((-50.0,), (20.0 * c * c, 12.0 * c, 1.0), 3.0 * c)
    i2 = ar_index(ar_reference(p), -50.0, 2.5 * c, 25.0 * c * c, 12.0 * c)
    assert i2 == pytest.approx(i1, rel=1e-6)


@pytest.mark.parametrize("a, b", [(20.0, 12.0), (9.0, 6.0), (16.0, 2.0), (0.0, 5.0),
                                  (1e-6, 3.0)])
def test_sopdt_step_closed_form(a, b):
    """Over-, critically, underdamped and first order against the exact discretisation."""
    t = np.linspace(0.0, 60.0, 6001)
    y = sampled_step_response(sopdt(1.5, 2.3, a=a, b=b), 60.0, 6001)
    assert np.max(np.abs(step(t, 1.5, 2.3, a, b) - y)) < 1e-9


def test_best_fit_recovers_an_sopdt_plant():
    best = best_sopdt(PLANT1)
    assert best["I"] < 1e-8
    assert (best["K"], best["theta"], best["a"], best["b"]) == pytest.approx(
        (2.0, 3.0, 20.0, 12.0), rel=1e-5)


def test_best_fit_beats_hand_made_approximations():
    """(s+1)^-4 and a right-half-plane zero plant: the fit is no worse than Skogestad's half
    rule (SOPDT and FOPDT) nor the critically damped model with the same Tar."""
    lag4 = PlantSpec.from_factored(1.0, [1.0] * 4, [], 0.0)
    ref = ar_reference(lag4)
    best = best_sopdt(lag4, ref)
    half_sopdt = ar_index(ref, 1.0, 1.5, 1.5, 2.5)  # T1 1, T2 1.5, theta 1.5
    half_fopdt = ar_index(ref, 1.0, 2.5, 0.0, 1.5)  # T 1.5, theta 2.5
    critical = ar_index(ref, 1.0, 1.0, 2.25, 3.0)  # (1.5 s + 1)^2 e^-s
    assert 0.0 < best["I"] <= min(half_sopdt, half_fopdt, critical)
    assert best["I"] < 0.7 * half_sopdt
    rhp = PlantSpec.from_factored(-4.0, [2.0, 2.0, 2.0], [-1.0], 0.5)
    ref = ar_reference(rhp)
    best = best_sopdt(rhp, ref)
    # half rule: the inverse response as dead time: theta 0.5 + 1 + 1, T1 2, T2 3
    assert 0.0 < best["I"] <= ar_index(ref, -4.0, 2.5, 6.0, 5.0)


def test_ultimate_period_of_the_paper_plants():
    """The Tu of plants 1, 3 and 5 in docs/method.md 9.1, and the same for a negative gain."""
    p3 = PlantSpec.from_factored(10.0 / 27.0, [2.0, 4.0] + [1.0 / 3.0] * 3, [], 4.0)
    p5 = PlantSpec((2.0,), (50.0, 15.0, 1.0), 1.0)
    for p, tu in ((PLANT1, 16.20145), (p3, 19.13546), (p5, 11.65988)):
        assert ultimate_period(p) == (pytest.approx(tu, abs=2e-5), "plant")
    neg = PlantSpec((-2.0,), PLANT1.den, PLANT1.delay)
    assert ultimate_period(neg)[0] == pytest.approx(16.20145, abs=2e-5)


def test_ultimate_period_without_phase_crossover_uses_the_hold():
    lag2 = PlantSpec.from_factored(1.0, [1.0, 1.0], [], 0.0)
    assert math.isnan(phase_crossover(lag2))
    assert ultimate_period(lag2) == (pytest.approx(math.nan, nan_ok=True), "none")
    tu, source = ultimate_period(lag2, sample_time=0.01)
    # -180 deg at arg: 2 atan(w) + w h/2 = pi, i.e. w ~ sqrt(4/h) for small h
    w = 2.0 * math.pi / tu
    assert source == "zoh" and 2.0 * math.atan(w) + 0.005 * w == pytest.approx(math.pi)
    lag3 = PlantSpec.from_factored(1.0, [1.0] * 3, [], 0.0)  # w_u = sqrt(3)
    assert ultimate_period(lag3, 0.01) == (pytest.approx(2 * math.pi / math.sqrt(3)), "plant")


def test_ultimate_period_of_a_lead_without_dead_time_is_that_of_the_relays_delay():
    # (0.9 s + 1)/(s + 1)^2 stays above -90 deg: with the hold's h/2 alone it crosses -180 deg
    # within 4 scans (the sampled loop cycles on its scans), so that is no ultimate period;
    # with the delay a relay tuner gives its relay, that loop's is
    lead = PlantSpec.from_factored(1.0, [1.0, 1.0], [0.9], 0.0)
    h = 0.01
    assert ultimate_period(lead, h) == (pytest.approx(math.nan, nan_ok=True), "none")
    tu, source = ultimate_period(lead, h, relay_delay=5 * h)
    w = 2.0 * math.pi / tu
    assert source == "relay_delay" and tu > 4 * h
    assert (math.atan(0.9 * w) - 2.0 * math.atan(w) - 5.5 * h * w
            == pytest.approx(-math.pi, rel=1e-9))
