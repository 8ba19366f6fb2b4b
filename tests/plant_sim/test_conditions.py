"""The simulated process's signal conditions (plant_sim.conditions) and integrating plants."""

import numpy as np
import pytest

from plant_sim.conditions import actuate, measure, signal_tuple, spike_generator
from plant_sim.kernel import simulate
from plant_sim.model import PlantError, PlantSpec, discretize

H = 0.1


def test_all_off_leaves_pv_and_the_output_untouched():
    sg = signal_tuple(sample_time=H)
    rng = spike_generator(0)
    for k, pv in enumerate((0.123456789, -3.5, 1e-300)):
        assert measure(sg, pv, k, rng) == pv
    assert actuate(sg, 7.0, 7.0, 1.2345) == (1.2345, 7.0, 7.0)


def test_quantization_rounds_to_the_nearest_lsb():
    sg = signal_tuple(quantization=0.25, sample_time=H)
    rng = spike_generator(0)
    assert [measure(sg, v, 0, rng) for v in (0.1, 0.13, -0.13, 1.374, 1.376)] == [
        0.0, 0.25, -0.25, 1.25, 1.5]


def test_drift_is_linear_in_time():
    sg = signal_tuple(drift=0.02, sample_time=H)
    rng = spike_generator(0)
    assert measure(sg, 1.0, 0, rng) == 1.0
    assert measure(sg, 1.0, 500, rng) == pytest.approx(2.0, abs=1e-12)


def test_spikes_come_at_the_rate_with_both_signs_and_repeat_with_the_seed():
    sg = signal_tuple(spike_rate=0.01, spike_amplitude=3.0, sample_time=H)

    def spikes(seed):
        rng = spike_generator(seed)
        return np.array([measure(sg, 0.0, k, rng) for k in range(20_000)])

    a = spikes(4)
    assert set(np.unique(a)) == {-3.0, 0.0, 3.0}
    assert 140 <= np.count_nonzero(a) <= 260  # 200 expected
    assert np.count_nonzero(a > 0) > 60 and np.count_nonzero(a < 0) > 60
    np.testing.assert_array_equal(a, spikes(4))
    assert not np.array_equal(a, spikes(5))


def test_rate_limit_slews_the_output():
    sg = signal_tuple(rate_limit=2.0, sample_time=H)  # 0.2 per scan
    slewed, position, out = 0.0, 0.0, []
    for _ in range(8):
        u, slewed, position = actuate(sg, slewed, position, 1.0)
        out.append(u)
    np.testing.assert_allclose(out, [0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0, 1.0])


def test_backlash_is_a_dead_band_of_its_total_width():
    sg = signal_tuple(backlash=0.5, sample_time=H)
    state = (10.0, 10.0)
    out = []
    for cv in (10.2, 10.5, 11.0, 10.8, 10.5, 10.4, 11.0):
        u, *state = actuate(sg, *state, cv)
        out.append(u)
    np.testing.assert_allclose(out, [10.0, 10.25, 10.75, 10.75, 10.75, 10.65, 10.75])


def test_an_integrating_plant_ramps_at_its_velocity_gain():
    spec = PlantSpec((1.0,), (5.0, 1.0, 0.0), 2.0)  # e^-2s / (s (5s + 1))
    assert spec.integrating and spec.gain == 1.0
    assert PlantSpec.from_factored(1.0, (5.0,), delay=2.0, integrating=True) == spec
    y = simulate(discretize(spec, H), np.full(2000, 0.5))
    slope = np.diff(y[-100:]) / H
    np.testing.assert_allclose(slope, 0.5, rtol=1e-9)
    # after the dead time and the lag: y = 0.5 (t - 2 - 5 (1 - e^{-(t-2)/5}))
    t = 150.0
    assert y[int(t / H)] == pytest.approx(0.5 * (t - 2.0 - 5.0), rel=1e-9)


@pytest.mark.parametrize("den, message", [
    ((1.0, 0.0, 0.0), "more than one pole at 0"),
    ((1.0, -1.0, 0.0), "unstable plant: pole at 1"),
])
def test_a_double_integrator_or_an_unstable_lag_is_refused(den, message):
    with pytest.raises(PlantError, match=message):
        PlantSpec((1.0,), den, 1.0)
