"""Every fault the block reports, driven through a whole test on a simulated process, and
what the block does then: output back to u0, old PID settings, the mode before the test."""

import math

import numpy as np
import pytest

from autotuner.enums import PHASE_NAMES, ErrorId, Mode, Phase, WarningBit
from autotuner.function_block import FunctionBlock
from autotuner.settings import PidSettings, TunerSettings
from plant_sim.model import PlantSpec, discretize
from scan_cycle.process_io import SimulatedProcess

H = 0.01
U0 = 50.0
PLANT1 = PlantSpec.from_factored(2.0, (10.0, 2.0), delay=3.0)
PID = PidSettings(kp=0.5, ti=10.0, td=0.0, out_min=0.0, out_max=100.0)

pytestmark = pytest.mark.slow


class Faulty:
    """A simulated process with a fault switched on when ``when(fb)`` first holds."""

    def __init__(self, fb, plant=PLANT1, noise=None, when=None, pv=None, fresh=True,
                 load=0.0, h=H):
        self.fb = fb
        self.sim = SimulatedProcess(discretize(plant, h), U0, np.zeros(0) if noise is None
                                    else noise, 10**9, 0.0)
        self.when = when or (lambda fb: False)
        self.pv = pv
        self.fresh = fresh
        self.load = load
        self.active = False

    def read(self):
        y, _ = self.sim.read()
        self.active = self.active or self.when(self.fb)
        if not self.active:
            return y, True
        fresh = self.fresh() if callable(self.fresh) else self.fresh
        return (self.pv(y) if self.pv else y), fresh

    def write(self, cv):
        self.sim.write(cv + (self.load if self.active else 0.0))


PAPER = TunerSettings(sample_time=H, relay_amplitude=0.1, profile="paper")  # every phase


def run(tuner=None, max_scans=300_000, sp=None, mode=lambda fb, k: Mode.AUTO,
        abort=lambda fb, k: False, plant=PLANT1, **fault):
    """A whole test from a loop settled at U0 (setpoint K*U0); returns the block, the PID
    settings before the test and the outputs."""
    h = tuner.sample_time if tuner else H
    fb = FunctionBlock(tuner or TunerSettings(sample_time=H, relay_amplitude=0.1), PID)
    sp0 = plant.gain * U0
    sp = sp or (lambda fb, k: sp0)
    fb.settle(U0, sp0)
    process = Faulty(fb, plant=plant, h=h, **fault)
    before = fb.pid_settings
    cvs = []
    for k in range(max_scans):
        pv, fresh = process.read()
        cv = fb.scan(pv, sp(fb, k), mode(fb, k), start=k >= 10, abort=abort(fb, k),
                     manual_value=U0, pv_fresh=fresh)
        process.write(cv)
        cvs.append(cv)
        if k > 10 and not fb.busy:
            break
    return fb, before, np.array(cvs)


def in_phase(phase, after=0.0):
    return lambda fb: fb.phase == phase and fb.state[0]["phase_scans"] * H >= after


def assert_aborted(fb, before, cvs, error_id, mode=Mode.AUTO):
    assert fb.error_id == error_id, fb.error_message
    assert not fb.busy and not fb.done
    assert fb.pid_settings == before
    assert fb.mode == mode
    assert cvs[-1] == pytest.approx(fb.state[0]["u0"], abs=1e-12)
    assert np.all(np.isfinite(cvs)) and cvs.min() >= 0.0 and cvs.max() <= 100.0


def test_pv_not_finite():
    fb, before, cvs = run(when=in_phase(Phase.RELAY1, 5.0), pv=lambda y: math.nan)
    assert_aborted(fb, before, cvs, ErrorId.PV_NOT_FINITE)


def test_abort_command():
    fb, before, cvs = run(abort=lambda fb, k: fb.phase == Phase.RELAY1)
    assert_aborted(fb, before, cvs, ErrorId.ABORTED)


def test_manual_override_returns_to_manual():
    fb, before, cvs = run(mode=lambda fb, k: Mode.MANUAL if fb.phase == Phase.RELAY1
                          or fb.mode == Mode.MANUAL else Mode.AUTO)
    assert_aborted(fb, before, cvs, ErrorId.MANUAL_OVERRIDE)


def test_setpoint_change():
    fb, before, cvs = run(sp=lambda fb, k: 101.0 if k > 2000 else 100.0)
    assert_aborted(fb, before, cvs, ErrorId.SETPOINT_CHANGED)


def test_pv_out_of_band_configured_band_in_the_pretest():
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, pv_band=1.0)
    fb, before, cvs = run(tuner, when=in_phase(Phase.GAIN_PRETEST, 20.0), pv=lambda y: y + 5.0)
    assert_aborted(fb, before, cvs, ErrorId.PV_OUT_OF_BAND)


def test_pv_out_of_band_default_band_after_the_pretest():
    fb, before, cvs = run(when=in_phase(Phase.RELAY1, 0.5), pv=lambda y: y + 1.0)
    assert_aborted(fb, before, cvs, ErrorId.PV_OUT_OF_BAND)


def test_stale_input():
    fb, before, cvs = run(when=in_phase(Phase.RELAY1, 2.0), fresh=False)
    assert_aborted(fb, before, cvs, ErrorId.STALE_INPUT)
    # a few stale scans are held and do not abort
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, stale_scans=10**9)
    fb, before, _ = run(tuner, when=in_phase(Phase.RELAY1, 2.0), fresh=False,
                        max_scans=30_000)
    assert fb.busy and fb.phase == Phase.RELAY1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_lost_pv_scans_leave_a_noise_free_test_as_it_was(seed):
    """Plant 1 at a 0.2 s scan, 2 % of the pv lost through the test: the next fresh pv
    corrects the held scans' substitutes, so the pretest ends on its extrapolated final
    value at the same time and the record fit still finds no need for the second
    experiment (uncorrected, the pretest ends 48-58 s into the test against 32 s)."""
    tuner = TunerSettings(sample_time=0.2, relay_amplitude=0.1)
    rng = np.random.default_rng(seed)
    lost = []

    def fresh():
        lost.append(rng.random() < 0.02)
        return not lost[-1]

    clean, _, _ = run(tuner)
    lossy, _, cvs = run(tuner, when=lambda fb: fb.busy, fresh=fresh)
    assert lossy.done and sum(lost) > 0.01 * len(cvs)
    ends = [fb.state[0]["phase_end"][Phase.GAIN_PRETEST] for fb in (clean, lossy)]
    assert ends[1] == ends[0]
    assert math.isnan(lossy.state[0]["phase_start"][Phase.RELAY2])  # no second experiment
    m = lossy.result().model
    assert m.K == pytest.approx(2.0, rel=1e-5) and m.theta == pytest.approx(3.0, abs=1e-3)
    assert m.T1 == pytest.approx(10.0, rel=1e-3) and m.T2 == pytest.approx(2.0, rel=1e-3)


def test_no_steady_state():
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, pretest_timeout=20.0)
    fb, before, cvs = run(tuner)
    assert_aborted(fb, before, cvs, ErrorId.NO_STEADY_STATE)


def test_no_response():
    # the falling edge's timer (the paper profile: a converged pretest) waits 1 s of the 3 s
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, dead_time_timeout=1.0,
                          profile="paper")
    fb, before, cvs = run(tuner)
    assert_aborted(fb, before, cvs, ErrorId.NO_RESPONSE)
    assert fb.state[0]["phase_end"][Phase.GAIN_PRETEST] > 0.0  # the pretest saw the step
    # the rising step's (the short profile's dead time when it extrapolated the final value)
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, pretest_timeout=2.0)
    fb, before, cvs = run(tuner)
    assert_aborted(fb, before, cvs, ErrorId.NO_RESPONSE)
    assert fb.state[0]["response_scans"] == 0


def test_no_oscillation_when_the_sensor_freezes():
    # the sensor keeps sending its last value (fresh frames, frozen reading)
    frozen = {}
    fb, before, cvs = run(when=in_phase(Phase.RELAY1, 30.0),
                          pv=lambda y: frozen.setdefault("y", y))
    assert_aborted(fb, before, cvs, ErrorId.NO_OSCILLATION)


def test_not_converging():
    # (the paper profile: its cycles must agree to period_tol)
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, period_tol=1e-15,
                          amplitude_tol=1e-15, max_cycles=8, profile="paper")
    fb, before, cvs = run(tuner)
    assert_aborted(fb, before, cvs, ErrorId.NOT_CONVERGING)


def test_amplitude_too_large():
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, max_amplitude=0.01)
    fb, before, cvs = run(tuner)
    assert_aborted(fb, before, cvs, ErrorId.AMPLITUDE_TOO_LARGE)


def test_integrating_process():
    state = {"y": 100.0}

    def ramp(y):  # pv integrates the output change: an integrating process
        state["y"] += 0.02 * (fb_holder[0].state[0]["cv"] - U0) * H
        return state["y"]

    fb_holder = []
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, pv_band=1e6)
    fb = FunctionBlock(tuner, PID)
    fb_holder.append(fb)
    fb.settle(U0, 100.0)
    for k in range(200_000):
        pv = ramp(0.0) if k > 10 else 100.0
        fb.scan(pv, 100.0, Mode.AUTO, start=k >= 10)
        if k > 10 and not fb.busy:
            break
    assert fb.error_id == ErrorId.PLANT_INTEGRATING, fb.error_message


def test_load_step_of_5_percent_in_the_first_limit_cycle():
    fb, before, cvs = run(when=in_phase(Phase.RELAY1, 20.0), load=5.0)
    assert_aborted(fb, before, cvs, ErrorId.LOAD_DISTURBANCE)


def test_short_profile_load_step_in_the_second_experiment_is_a_load_disturbance():
    # the duty cycle of the cycles it would measure is biased: no model from them. (Three
    # lags: the step and the first experiment do not explain the record, relay2 runs.)
    plant = PlantSpec.from_factored(2.0, (10.0, 2.0, 1.0), (), 2.0)
    fb, before, cvs = run(when=in_phase(Phase.RELAY2, 20.0), load=0.03, plant=plant)
    assert_aborted(fb, before, cvs, ErrorId.LOAD_DISTURBANCE)


def test_short_profile_load_step_in_the_first_experiment_is_compensated_and_warned():
    fb, before, cvs = run(when=in_phase(Phase.RELAY1, 20.0), load=0.03)
    assert fb.done, fb.error_message
    assert fb.state[0]["warnings"] & WarningBit.DISTURBANCE_HANDLED
    assert abs(fb.state[0]["u_bias"] + 0.03) <= 0.1 * 0.1 * 1.05


def test_small_load_step_is_compensated_and_warned():
    fb, before, cvs = run(PAPER, when=in_phase(Phase.RELAY1, 40.0), load=0.03)
    r = fb.result()
    assert fb.done, fb.error_message
    assert fb.state[0]["warnings"] & WarningBit.DISTURBANCE_HANDLED
    # re-centred until the cycle's mean relay output is below 0.1 B (documented criterion)
    assert abs(fb.state[0]["u_bias"] + 0.03) <= 0.1 * 0.1 * 1.05
    assert r.model.T1 == pytest.approx(10.0, rel=0.05)
    assert r.model.T2 == pytest.approx(2.0, rel=0.1)


def test_measurements_inconsistent_on_a_dead_time_dominant_first_order_process():
    plant = PlantSpec.from_factored(1.0, (1.0,), delay=5.0)  # e^-5s / (s + 1): a < 0
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, record_fit=False,
                          profile="paper")
    fb, before, cvs = run(tuner, plant=plant)
    assert_aborted(fb, before, cvs, ErrorId.MEASUREMENTS_INCONSISTENT)


def test_the_record_fit_identifies_a_dead_time_dominant_first_order_process():
    plant = PlantSpec.from_factored(1.0, (1.0,), delay=5.0)  # no closed form (a < 0)
    fb, _, _ = run(TunerSettings(sample_time=H, relay_amplitude=0.1), plant=plant)
    r = fb.result()
    assert r.status == "done", r.error
    assert r.model_closed_form is None and r.model_used == "record_fit"
    m = r.model
    assert m.K == pytest.approx(1.0, rel=1e-3)
    assert m.theta + m.T2 == pytest.approx(5.0, abs=0.02)  # the small second lag is delay
    assert m.T1 == pytest.approx(1.0, rel=0.02)


def test_a_noisy_pretest_its_timeout_ends_unsettled_warns_and_recommends_a_timeout():
    # 1 % noise: the tail is not flat at 80 s (it is at about 130 s with the default
    # timeout); the test goes on, the record fit gives the gain, and the result says so
    noise = np.random.default_rng(3).normal(0.0, 0.002, 300_000)
    tuner = TunerSettings(sample_time=H, relay_amplitude=0.1, pretest_timeout=80.0)
    fb, _, _ = run(tuner, noise=noise, when=lambda fb: True, pv=lambda y: y)
    st, r = fb.state[0], fb.result()
    assert r.status == "done", r.error
    assert st["warnings"] & WarningBit.PRETEST_UNSETTLED
    assert "pretest_unsettled" in [w["name"] for w in r.warnings]
    assert st["pretest_duration"] == pytest.approx(80.0, abs=2 * H)
    assert r.measurements["recommended_pretest_timeout"] == pytest.approx(160.0)
    assert r.model.K == pytest.approx(2.0, rel=2e-3)
    default, _, _ = run(TunerSettings(sample_time=H, relay_amplitude=0.1), noise=noise,
                        when=lambda fb: True, pv=lambda y: y)
    assert default.done and not default.state[0]["warnings"] & WarningBit.PRETEST_UNSETTLED
    assert default.state[0]["pretest_duration"] > 80.0
    assert math.isnan(default.state[0]["recommended_pretest_timeout"])


def test_noise_high_warns_and_recommends_an_amplitude():
    noise = np.random.default_rng(3).normal(0.0, 0.02, 300_000)  # 10 % of K B
    fb, _, _ = run(noise=noise, when=lambda fb: True, pv=lambda y: y)
    st = fb.state[0]
    assert st["warnings"] & WarningBit.NOISE_HIGH
    assert st["recommended_amplitude"] == pytest.approx(
        2 * 0.1 * st["noise_std"] / abs(st["K_pretest"] * 0.1) / 0.05, rel=1e-9)
    assert st["recommended_amplitude"] > 0.1


# what each phase has measured when it begins (the measurements an abort there keeps)
_MEASURED_BEFORE = {
    Phase.FREEZE: (),
    Phase.GAIN_PRETEST: ("noise_std",),
    Phase.DEAD_TIME: ("noise_std", "K", "K_pretest"),
    Phase.RELAY1: ("K", "dead_time"),
    Phase.SAT_RELAY1: ("K", "dead_time", "Ku1", "amplitude1", "period1_relay",
                       "limit_cycle_delay"),
    Phase.RELAY2: ("K", "dead_time", "Ku1", "omega1", "period1"),
    Phase.SAT_RELAY2: ("K", "dead_time", "Ku1", "omega1", "Ku2", "period2_relay"),
    Phase.COMPUTE: ("K", "dead_time", "Ku1", "omega1", "Ku2", "omega2"),
    Phase.REFINE: ("K", "dead_time", "Ku1", "omega1", "Ku2", "omega2"),
    Phase.FIT: ("K", "dead_time", "Ku1", "omega1", "Ku2", "omega2"),
    Phase.TUNE: ("K", "dead_time", "Ku1", "omega1", "Ku2", "omega2"),
}
_MODEL_FIELDS = ("theta", "theta_c", "Tm", "a", "b", "T1", "T2", "rtheta", "ra", "rb", "rT1",
                 "rT2", "fK", "ftheta", "fa", "fb", "new_kp", "new_ti", "new_td")


@pytest.mark.parametrize("phase", list(_MEASURED_BEFORE), ids=lambda p: PHASE_NAMES[p])
def test_abort_in_every_phase_hands_back_no_model(phase):
    # the abort command's rising edge on the first scan of the phase: u0 and the old PID
    # settings back, no model and no settings in the result or the state (compute, refine,
    # fit and tune had models in the state already), and what was measured kept for diagnosis
    fb, before, cvs = run(PAPER, abort=lambda fb, k: fb.phase == phase)
    assert_aborted(fb, before, cvs, ErrorId.ABORTED)
    s = fb.state[0]
    assert math.isfinite(s["phase_start"][phase]) and math.isfinite(s["phase_end"][phase])
    assert all(math.isnan(s["phase_start"][p]) for p in range(phase + 1, Phase.TUNE + 1))
    r = fb.result()
    assert r.status == "error" and r.error["name"] == "aborted"
    assert r.model is None and r.model_closed_form is None and r.model_refined is None
    assert r.model_record_fit is None and r.model_critical is None and r.pid is None
    assert r.model_used is None and r.candidates is None and r.theta_source is None
    for name in _MODEL_FIELDS:
        assert math.isnan(s[name]), name
    assert s["form"] == s["rform"] == s["refined"] == s["fform"] == s["fitted"] == 0
    assert np.all(np.isnan(s["cand_fit"]))
    for key in _MEASURED_BEFORE[phase]:
        assert r.measurements[key] is not None, key
