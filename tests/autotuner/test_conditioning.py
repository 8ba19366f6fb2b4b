"""The measurement's conditioning before the detectors (autotuner.conditioning)."""

import math

import numpy as np
import pytest

from autotuner.conditioning import (
    DR_PENDING,
    DR_RATE,
    DR_Y_REF,
    DRIFT_SLOTS,
    LS_COUNT,
    LS_GRID,
    LS_MIN,
    LSB_SLOTS,
    OL_ARMED,
    OL_COUNT,
    OUTLIER_SLOTS,
    drift_freeze_sample,
    drift_removed,
    drift_reset,
    freeze_noise,
    lsb_reset,
    lsb_sample,
    outlier_reset,
    without_outlier,
)

H = 0.1


def _filtered(values, threshold, replace=False):
    m = np.zeros(OUTLIER_SLOTS)
    outlier_reset(m)
    return m, [without_outlier(m, v, threshold, replace) for v in values]


def test_a_smooth_response_and_a_step_that_stays_pass_untouched():
    ramp = list(np.linspace(0.0, 3.0, 40))
    step = [0.0] * 5 + [10.0] * 5 + [0.0] * 5  # jumps that stay for more than a scan
    for values in (ramp, step):
        m, out = _filtered(values, 4.0)
        assert out == values and m[OL_ARMED] == 0.0


def test_the_first_spike_arms_the_filter_and_later_spikes_are_replaced():
    values = [1.0, 1.0, 11.0, 1.0, 1.0, 1.0, -9.0, 1.0, 1.0, 1.0]
    m, out = _filtered(values, 4.0)
    assert out[2] == 11.0  # not yet known to be a spike: passed
    assert out[6] == 1.0  # replaced by the last accepted pv
    assert out[:6] == values[:6] and out[7:] == values[7:]
    assert m[OL_ARMED] == 1.0 and m[OL_COUNT] == 2.0


def test_armed_a_real_step_is_taken_one_scan_late():
    values = [0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 10.0, 10.0, 10.0]
    _, out = _filtered(values, 4.0)
    assert out[6:] == [0.0, 10.0, 10.0]


def test_the_largest_accepted_change_is_kept_for_the_threshold():
    from autotuner.conditioning import OL_RISE

    m, _ = _filtered([0.0, 0.5, 1.5, 9.0, 9.0, 8.0], 4.0)  # 7.5 jumped and stayed
    assert m[OL_RISE] == 7.5 and m[OL_ARMED] == 0.0


def test_replace_replaces_the_first_spike_too_and_threshold_zero_is_off():
    values = [2.0, 2.0, 7.0, 2.0, 2.0]
    assert _filtered(values, 1.0, replace=True)[1] == [2.0] * 5
    assert _filtered(values, 0.0, replace=True)[1] == values


def _freeze(pv, noise=0.0, window=50):
    m = np.zeros(DRIFT_SLOTS)
    drift_reset(m)
    pending = []
    for k, v in enumerate(pv):
        drift_freeze_sample(m, v, (k + 1) * H, window, noise, H)
        pending.append(m[DR_PENDING])
    return m, pending


def test_a_still_or_noisy_freeze_has_no_drift():
    m, pending = _freeze(np.full(100, 3.25))
    assert m[DR_RATE] == 0.0 and not any(pending)
    noise = np.random.default_rng(1).normal(0.0, 0.01, 100)
    m, pending = _freeze(3.25 + noise, noise=0.01)
    assert m[DR_RATE] == 0.0 and not any(pending)
    assert drift_removed(m, 5.0, 100.0) == 5.0


def test_a_steady_drift_is_measured_and_removed_from_the_end_of_the_freeze():
    t = np.arange(1, 101) * H
    m, pending = _freeze(7.0 + 0.002 * t)
    assert m[DR_RATE] == pytest.approx(0.002, rel=1e-6)
    assert m[DR_Y_REF] == pytest.approx(7.0 + 0.002 * 10.0, abs=1e-9)
    assert drift_removed(m, 7.02 + 0.002 * 90.0, 100.0) == pytest.approx(7.02, abs=1e-9)


def test_a_drift_behind_a_transient_holds_the_freeze_until_it_settles():
    t = np.arange(1, 1001) * H  # the drift's slope builds up as a lag of 5 s settles
    pv = 0.01 * (t - 5.0 * (1.0 - np.exp(-t / 5.0)))
    m, pending = _freeze(pv)
    first = pending.index(0.0, 100) if 0.0 in pending[100:] else None
    assert pending[99] == 1.0  # at the freeze's nominal end the slope still changes
    assert first is not None and first < 1000
    assert m[DR_RATE] == pytest.approx(0.01, rel=0.1)
    assert math.isfinite(m[DR_Y_REF])


def test_the_freeze_noise_leaves_out_the_step_of_a_removed_drift():
    # a noise-free pv drifting 0.002 pv/s at h = 0.1 s changes 2e-4 every scan: no noise. The
    # differences of a noisy drifting pv are the noise's, less that step
    from autotuner.records import TUNER_STATE, new_record

    rate, n = 0.002, 149
    st = new_record(TUNER_STATE)[0]
    st.drift[DR_RATE] = rate
    st.dy2_sum = n * (rate * H) ** 2
    assert freeze_noise(st, n, H) == 0.0
    d = np.diff(rate * H * np.arange(n + 1) + 0.01 * np.random.default_rng(3).standard_normal(
        n + 1))
    st.dy2_sum = float(np.sum(d * d))
    assert freeze_noise(st, n, H) == pytest.approx(0.01, rel=0.15)
    assert freeze_noise(st, n, H) < math.sqrt(st.dy2_sum / (2.0 * n))


def _lsb(values):
    m = np.zeros(LSB_SLOTS)
    lsb_reset(m)
    for v in values:
        lsb_sample(m, v)
    return m


def test_the_lsb_is_the_smallest_change_of_a_quantized_pv():
    q = 100.0 / 4096.0
    t = np.arange(300) * 0.1
    pv = 50.0 + 10.0 * (1.0 - np.exp(-t / 5.0))
    m = _lsb(q * np.floor(pv / q + 0.5))
    assert m[LS_GRID] == 1.0 and m[LS_COUNT] >= 20
    assert m[LS_MIN] == pytest.approx(q, rel=1e-9)


@pytest.mark.parametrize("kind", ["smooth", "noisy", "faint noise", "rounding"])
def test_a_smooth_or_noisy_pv_is_not_quantized(kind):
    t = np.arange(300) * 0.1
    pv = 50.0 + 10.0 * (1.0 - np.exp(-t / 5.0))
    if kind == "noisy":
        pv = np.full(300, 50.0) + np.random.default_rng(2).normal(0.0, 0.01, 300)
    if kind == "faint noise":  # Euclid's remainders of any reals end at the tolerance
        pv = np.full(300, 500.0) + np.random.default_rng(2).normal(0.0, 1e-5, 300)
    if kind == "rounding":  # changes of a few ulp are the arithmetic's: never counted
        pv = 50.0 + np.arange(300) % 3 * 2.0 ** -40
    m = _lsb(pv)
    if kind == "rounding":
        assert m[LS_COUNT] == 0.0
    else:
        assert m[LS_GRID] == 0.0


def test_the_new_errors_are_named_at_the_end_of_the_enum():
    from autotuner.enums import ERROR_MESSAGES, ERROR_NAMES, ErrorId

    assert (ErrorId.DRIFT, ErrorId.ACTUATOR_LIMITED) == (20, 21) == (len(ErrorId) - 2,
                                                                       len(ErrorId) - 1)
    assert ERROR_NAMES[20:] == ("drift", "actuator_limited")
    assert len(ERROR_NAMES) == len(ERROR_MESSAGES) == len(ErrorId)


@pytest.mark.parametrize("field", ["actuator_rate", "actuator_backlash"])
def test_the_actuator_settings_are_checked(field):
    from autotuner.settings import SettingsError, TunerSettings

    with pytest.raises(SettingsError, match=f"{field} must be at least 0"):
        TunerSettings(**{field: -1.0})


def test_a_backlash_as_wide_as_the_swing_refuses_the_test():
    from autotuner.enums import ErrorId, Mode
    from autotuner.function_block import FunctionBlock
    from autotuner.settings import PidSettings, TunerSettings

    fb = FunctionBlock(TunerSettings(sample_time=0.1, relay_amplitude=1.0,
                                     actuator_backlash=2.0), PidSettings())
    fb.scan(50.0, 50.0, Mode.AUTO, start=False, manual_value=50.0)
    fb.scan(50.0, 50.0, Mode.AUTO, start=True, manual_value=50.0)
    assert fb.error_id == ErrorId.ACTUATOR_LIMITED and not fb.busy
