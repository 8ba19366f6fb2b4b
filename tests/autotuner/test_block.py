"""The function block's scan step: modes, commands, abort/restore, bumpless transfer, limits,
and whole simulated tests on the paper's plant 1."""

import math

import numpy as np
import pytest

from autotuner.block import _correct_block_record, scan_step
from autotuner.enums import Candidate, ErrorId, Mode, Phase, WarningBit
from autotuner.identify import time_constants
from autotuner.oe_fit import OE_COUNT, OE_DECIM, OE_N, OE_YSUM, oe_record_reset, oe_record_sample
from autotuner.records import PID_STATE, TUNER_STATE, new_record
from autotuner.result import THETA_SOURCES
from autotuner.settings import PidSettings, TunerSettings
from plant_sim.conditions import signal_tuple, spike_generator
from plant_sim.kernel import advance, output
from plant_sim.model import PlantSpec, discretize
from scan_cycle.sim_loop import run_simulation

H = 0.01
B = 0.1


class Block:
    """The block's four records and a scan() in the order of scan_step's arguments."""

    def __init__(self, tuner=None, pid=None):
        tuner = tuner or TunerSettings(sample_time=H, relay_amplitude=B, freeze_time=0.1)
        pid = pid or PidSettings(kp=0.5, ti=10.0, td=0.0, out_min=0.0, out_max=10.0)
        self.st = new_record(TUNER_STATE)
        self.tp = tuner.to_record()
        self.pp = pid.to_record()
        self.ps = new_record(PID_STATE)

    @property
    def s(self):
        return self.st[0]

    def scan(self, pv, sp, mode=Mode.AUTO, start=False, abort=False, manual=0.0):
        cv = scan_step(self.st, self.tp, self.pp, self.ps, pv, sp, mode, start, abort, manual)
        assert math.isfinite(cv)
        assert self.pp[0]["out_min"] <= cv <= self.pp[0]["out_max"]
        assert cv == self.s["cv"]
        return cv

    def settle_auto(self, u, pv=2.0, sp=2.0, scans=5):
        """Manual at u for one scan, then automatic with pv == sp: the output stays at u."""
        self.scan(pv, sp, Mode.MANUAL, manual=u)
        for _ in range(scans):
            self.scan(pv, sp)
        return self.s["cv"]

    def pid(self):
        p = self.pp[0]
        return float(p["kp"]), float(p["ti"]), float(p["td"])


# --- first scan, manual ----------------------------------------------------------------------


def test_first_scan_manual_initialises_and_outputs_the_manual_value():
    blk = Block()
    cv = blk.scan(2.0, 2.0, Mode.MANUAL, manual=3.0)
    assert cv == 3.0
    s = blk.s
    assert s["initialized"] == 1
    assert s["mode"] == Mode.MANUAL
    assert s["phase"] == Phase.IDLE
    assert s["busy"] == 0 and s["done"] == 0 and s["error"] == 0
    # the PID tracked the manual output: automatic continues from it
    assert blk.scan(2.0, 2.0) == pytest.approx(3.0, abs=1e-12)
    assert blk.s["mode"] == Mode.AUTO


def test_first_scan_auto_starts_bumpless_from_manual_value():
    blk = Block()
    cv = blk.scan(1.0, 3.0, Mode.AUTO, manual=7.0)
    assert blk.s["initialized"] == 1
    assert blk.s["mode"] == Mode.AUTO
    assert blk.s["phase"] == Phase.IDLE
    # integral seeded so that the PID starts from the given output, then integrates
    assert cv == pytest.approx(7.0 + 0.5 * H / 10.0 * 0.0, abs=1e-12)
    cv2 = blk.scan(1.0, 3.0, Mode.AUTO, manual=7.0)
    assert cv2 > cv
    assert blk.ps[0]["initialized"] == 1


@pytest.mark.parametrize("manual, expected", [(150.0, 10.0), (-5.0, 0.0), (math.nan, 0.0),
                                              (math.inf, 10.0), (4.5, 4.5)])
def test_manual_output_is_clipped_and_finite(manual, expected):
    blk = Block()
    assert blk.scan(2.0, 2.0, Mode.MANUAL, manual=manual) == expected
    assert blk.scan(2.0, 2.0, Mode.MANUAL, manual=manual) == expected


def test_manual_to_auto_is_bumpless_with_derivative_action():
    # The first scan of the block is in manual with the process at pv = 2 (not 0), then the
    # operator switches to automatic with pv = sp: the output must not move.
    blk = Block(pid=PidSettings(kp=0.5, ti=10.0, td=2.0, out_min=-10.0, out_max=10.0))
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=1.0)
    cvs = [blk.scan(2.0, 2.0) for _ in range(20)]
    assert max(abs(c - 1.0) for c in cvs) < 1e-6


def test_auto_with_nan_pv_holds_the_output():
    blk = Block()
    u = blk.settle_auto(4.0)
    assert blk.scan(math.nan, 2.0) == u
    assert blk.scan(2.0, math.nan) == u


# --- start command --------------------------------------------------------------------------


def test_start_enters_freeze_and_holds_the_output_before_start():
    blk = Block(tuner=TunerSettings(sample_time=H, relay_amplitude=B, freeze_time=0.5))
    # automatic with an error, so the PID output moves every scan before the start
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=4.0)
    for _ in range(10):
        u_before = blk.scan(1.9, 2.0)
    assert u_before != 4.0
    integral = float(blk.ps[0]["integral"])
    cv = blk.scan(1.9, 2.0, start=True)
    s = blk.s
    assert s["mode"] == Mode.TUNING and s["busy"] == 1 and s["phase"] == Phase.FREEZE
    # in automatic with integral action u0 is the PID's integral term (its steady output),
    # not the last output, which also holds the proportional part Kp e = 0.05
    assert s["u0"] == integral
    assert u_before - s["u0"] == pytest.approx(0.5 * 0.1, rel=0.01)
    assert cv == s["u0"]
    u0 = s["u0"]
    assert s["step_sign"] == 1.0
    assert (s["old_kp"], s["old_ti"], s["old_td"]) == blk.pid()
    # freeze: the output is held whatever pv does (a pv that wanders without drifting: a
    # steady drift extends the freeze, autotuner.conditioning)
    # (50 scans: a pv that moves is held at least FREEZE_NOISE_SCANS for its noise estimate)
    freeze_pv = [1.9 + 0.01 * (k % 3) for k in range(49)] + [1.91]
    for k in range(49):
        assert blk.scan(freeze_pv[k], 2.0, start=True) == u0
        assert blk.s["phase"] == Phase.FREEZE
    # then the relay steps up by B
    assert blk.scan(freeze_pv[-1], 2.0, start=True) == pytest.approx(u0 + B, rel=1e-15)
    assert blk.s["phase"] == Phase.GAIN_PRETEST
    assert blk.s["y0"] == pytest.approx(np.mean(freeze_pv), rel=1e-12)


def test_start_in_automatic_without_integral_action_freezes_the_last_output():
    # a P-only controller has no integral term to hold: u0 is the last output
    blk = Block(pid=PidSettings(kp=0.5, ti=0.0, out_min=0.0, out_max=10.0))
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=4.0)
    for _ in range(5):
        u_before = blk.scan(1.9, 2.0)
    cv = blk.scan(1.9, 2.0, start=True)
    assert blk.s["busy"] == 1
    assert blk.s["u0"] == u_before == cv


def test_start_initialises_the_noise_handling():
    # whatever an earlier test left: no noise, no filter, the parameter's hysteresis
    blk = Block(tuner=TunerSettings(sample_time=H, relay_amplitude=B, freeze_time=0.1,
                                    relay_hysteresis=0.003))
    blk.settle_auto(4.0)
    s = blk.s
    s["noise_std"], s["filter_scans"], s["hysteresis"] = 0.5, 77, 0.9
    s["dy2_sum"], s["y_sum"] = 12.0, 34.0
    blk.scan(2.0, 2.0, start=True)
    s = blk.s
    assert s["busy"] == 1
    assert s["noise_std"] == 0.0 and s["filter_scans"] == 1 and s["hysteresis"] == 0.003
    assert s["dy2_sum"] == 0.0 and s["y_sum"] == 0.0
    for name in ("K", "K_pretest", "dead_time", "theta", "Ku1"):
        assert math.isnan(s[name])


def test_start_acts_on_the_rising_edge_only():
    blk = Block()
    blk.settle_auto(4.0)
    blk.scan(2.0, 2.0, start=True)
    assert blk.s["busy"] == 1
    blk.scan(2.0, 2.0, start=True, abort=True)  # abort while start is still held
    assert blk.s["busy"] == 0 and blk.s["error_id"] == ErrorId.ABORTED
    for _ in range(20):  # start held high: no new test
        blk.scan(2.0, 2.0, start=True)
        assert blk.s["busy"] == 0 and blk.s["phase"] == Phase.IDLE
        assert blk.s["mode"] == Mode.AUTO
    blk.scan(2.0, 2.0, start=False)
    blk.scan(2.0, 2.0, start=True)  # a new rising edge starts again
    assert blk.s["busy"] == 1 and blk.s["phase"] == Phase.FREEZE
    assert blk.s["error"] == 0 and blk.s["error_id"] == ErrorId.NONE


def test_start_from_manual_freezes_the_manual_output():
    blk = Block()
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=3.3)
    cv = blk.scan(2.0, 2.0, Mode.MANUAL, start=True, manual=6.0)
    assert cv == 3.3  # u0 is the output before the start, not this scan's manual value
    assert blk.s["u0"] == 3.3
    assert blk.s["mode_before"] == Mode.MANUAL
    for _ in range(5):
        assert blk.scan(2.0, 2.0, Mode.MANUAL, manual=6.0) == 3.3


# --- abort and restore ------------------------------------------------------------------------


def _into_pretest(blk, pv=2.0, sp=2.0, mode=Mode.AUTO, u=4.0):
    """Settle, start, and run the freeze: the block ends in the gain pretest at u + B."""
    if mode == Mode.AUTO:
        blk.settle_auto(u, pv, sp)
    else:
        blk.scan(pv, sp, Mode.MANUAL, manual=u)
    blk.scan(pv, sp, mode, start=True, manual=u)
    for _ in range(15):
        blk.scan(pv, sp, mode, manual=u)
    assert blk.s["phase"] == Phase.GAIN_PRETEST
    assert blk.s["cv"] == pytest.approx(u + B)


def test_abort_command_restores_settings_output_and_mode():
    blk = Block()
    old = blk.pid()
    _into_pretest(blk)
    u0 = blk.s["u0"]
    blk.pp[0]["kp"], blk.pp[0]["ti"], blk.pp[0]["td"] = 9.0, 99.0, 9.9  # written meanwhile
    cv = blk.scan(2.0, 2.0, abort=True)
    s = blk.s
    assert cv == u0
    assert s["error"] == 1 and s["error_id"] == ErrorId.ABORTED
    assert s["busy"] == 0 and s["done"] == 0
    assert s["phase"] == Phase.IDLE and s["relay_out"] == 0.0
    assert s["mode"] == Mode.AUTO
    assert blk.pid() == old
    # automatic resumes bumplessly from u0
    assert blk.scan(2.0, 2.0) == pytest.approx(u0, abs=1e-12)


def test_abort_of_a_test_started_in_manual_returns_to_manual():
    blk = Block()
    _into_pretest(blk, mode=Mode.MANUAL, u=3.0)
    assert blk.scan(2.0, 2.0, Mode.MANUAL, abort=True, manual=3.0) == 3.0
    assert blk.s["mode"] == Mode.MANUAL
    assert blk.s["error_id"] == ErrorId.ABORTED
    assert blk.scan(2.0, 2.0, Mode.MANUAL, manual=5.0) == 5.0


def test_abort_held_high_before_the_start_does_not_abort():
    blk = Block()
    blk.settle_auto(4.0)
    blk.scan(2.0, 2.0, abort=True)
    blk.scan(2.0, 2.0, start=True, abort=True)
    for _ in range(30):
        blk.scan(2.0, 2.0, abort=True)
    assert blk.s["busy"] == 1 and blk.s["error"] == 0
    blk.scan(2.0, 2.0, abort=False)
    blk.scan(2.0, 2.0, abort=True)
    assert blk.s["busy"] == 0 and blk.s["error_id"] == ErrorId.ABORTED


def test_manual_override_during_the_test_aborts():
    blk = Block()
    old = blk.pid()
    _into_pretest(blk)
    u0 = blk.s["u0"]
    cv = blk.scan(2.0, 2.0, Mode.MANUAL, manual=7.0)
    assert cv == u0
    assert blk.s["error_id"] == ErrorId.MANUAL_OVERRIDE and blk.s["busy"] == 0
    assert blk.pid() == old
    # the override takes effect: manual output from the next scan
    assert blk.scan(2.0, 2.0, Mode.MANUAL, manual=7.0) == 7.0
    assert blk.s["mode"] == Mode.MANUAL


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_pv_during_the_test_aborts_with_a_finite_output(bad):
    blk = Block()
    old = blk.pid()
    _into_pretest(blk)
    u0 = blk.s["u0"]
    cv = blk.scan(bad, 2.0)
    assert cv == u0
    assert blk.s["error"] == 1 and blk.s["error_id"] == ErrorId.PV_NOT_FINITE
    assert blk.s["busy"] == 0 and blk.s["mode"] == Mode.AUTO
    assert blk.pid() == old
    for _ in range(5):  # still bad: the output is held
        assert blk.scan(bad, 2.0) == u0
    assert blk.scan(2.0, 2.0) == pytest.approx(u0, abs=1e-9)


def test_nan_setpoint_on_the_abort_scan_does_not_break_automatic():
    # The PID is tracked with the setpoint when the test ends; a non-finite setpoint on that
    # scan must not poison the controller: with a good setpoint again, automatic continues
    # from u0 (the block holds its output on a NaN setpoint in automatic).
    blk = Block()
    _into_pretest(blk)
    u0 = blk.s["u0"]
    assert blk.scan(2.0, math.nan, abort=True) == u0
    cvs = [blk.scan(2.0, 2.0) for _ in range(10)]
    assert max(abs(c - u0) for c in cvs) < 1e-9
    assert math.isfinite(blk.ps[0]["integral"])


def test_nan_setpoint_during_the_test_aborts_as_a_setpoint_change():
    # the test identifies the process around the setpoint it started with: a setpoint that
    # is no longer that one (here not even a number) ends the test, output back to u0
    blk = Block()
    old = blk.pid()
    _into_pretest(blk)
    u0 = blk.s["u0"]
    assert blk.scan(2.0, math.nan) == u0
    assert blk.s["busy"] == 0 and blk.s["error"] == 1
    assert blk.s["error_id"] == ErrorId.SETPOINT_CHANGED
    assert blk.pid() == old
    assert blk.scan(2.0, 2.0) == pytest.approx(u0, abs=1e-9)


# --- parameter and output-limit checks ----------------------------------------------------------


@pytest.mark.parametrize(
    "rec, field, value",
    [
        ("tp", "sample_time", 0.0),
        ("tp", "sample_time", math.nan),
        ("tp", "relay_amplitude", 0.0),
        ("tp", "relay_hysteresis", -0.1),
        ("tp", "steady_tol", 0.0),
        ("tp", "pretest_timeout", 0.0),
        ("tp", "min_cycles", 1),
        ("tp", "max_cycles", 4),
        ("tp", "sat_slope_factor", 1.0),
        ("tp", "dead_time_threshold", 0.0),
        ("tp", "cycle_timeout_factor", 0.0),
        ("tp", "ms_max", 1.0),
        ("tp", "ms_max", math.nan),
        ("pp", "out_max", 0.0),
        ("pp", "out_max", math.inf),
    ],
)
def test_invalid_parameters_give_parameter_invalid_and_no_test(rec, field, value):
    blk = Block()
    u = blk.settle_auto(4.0)
    old = blk.pid()
    getattr(blk, rec)[0][field] = value
    cv = blk.scan(2.0, 2.0, start=True)
    s = blk.s
    assert s["error"] == 1 and s["error_id"] == ErrorId.PARAMETER_INVALID
    assert s["busy"] == 0 and s["phase"] == Phase.IDLE and s["mode"] == Mode.AUTO
    assert blk.pid() == old
    if rec == "tp":  # the controller carries on normally
        assert cv == pytest.approx(u, abs=1e-9)
    for _ in range(5):
        blk.scan(2.0, 2.0, start=True)
        assert blk.s["busy"] == 0


def test_relay_step_outside_both_limits_gives_output_limits():
    blk = Block(pid=PidSettings(kp=0.5, ti=10.0, out_min=0.45, out_max=0.55))
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=0.5)
    cv = blk.scan(2.0, 2.0, Mode.MANUAL, start=True, manual=0.5)
    assert cv == 0.5
    s = blk.s
    assert s["error"] == 1 and s["error_id"] == ErrorId.OUTPUT_LIMITS
    assert s["busy"] == 0 and s["mode"] == Mode.MANUAL and s["phase"] == Phase.IDLE


def test_relay_that_fits_only_downward_is_refused():
    # the limit cycles swing u0 +- B, so both sides must fit inside the output limits
    blk = Block(pid=PidSettings(kp=0.5, ti=10.0, out_min=0.0, out_max=1.0))
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=0.95)
    cv = blk.scan(2.0, 2.0, Mode.MANUAL, start=True, manual=0.95)
    assert blk.s["busy"] == 0 and blk.s["error"] == 1
    assert blk.s["error_id"] == ErrorId.OUTPUT_LIMITS
    assert cv == pytest.approx(0.95, rel=1e-14)


def test_relay_that_fits_only_upward_is_refused():
    blk = Block(pid=PidSettings(kp=0.5, ti=10.0, out_min=0.0, out_max=1.0))
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=0.05)
    cv = blk.scan(2.0, 2.0, Mode.MANUAL, start=True, manual=0.05)
    assert blk.s["busy"] == 0 and blk.s["error"] == 1
    assert blk.s["error_id"] == ErrorId.OUTPUT_LIMITS
    assert cv == pytest.approx(0.05, rel=1e-14)


def test_relay_that_just_fits_on_both_sides_is_accepted():
    blk = Block(pid=PidSettings(kp=0.5, ti=10.0, out_min=0.0, out_max=1.0))
    blk.scan(2.0, 2.0, Mode.MANUAL, manual=0.5)
    blk.scan(2.0, 2.0, Mode.MANUAL, start=True, manual=0.5)
    assert blk.s["busy"] == 1 and blk.s["error"] == 0


# --- whole tests on the paper's plant 1 ----------------------------------------------------------


def run_plant(gain=2.0, lags=(10.0, 2.0), delay=3.0, u_init=1.0, out_min=-10.0, out_max=10.0,
              start_scan=100, post_scans=500, n_max=200_000, tuner=None, kp=0.5,
              noise_std=0.0, seed=0, h=H):
    """A whole test with scan_cycle.sim_loop.run_simulation (start held high from start_scan),
    white measurement noise of std noise_std on pv.

    Returns (block, scans run, pv, cv, phase traces)."""
    tuner = tuner or TunerSettings(sample_time=h, relay_amplitude=B)
    blk = Block(tuner, PidSettings(kp=math.copysign(kp, gain), ti=10.0, td=0.0,
                                   out_min=out_min, out_max=out_max))
    dp = discretize(PlantSpec.from_factored(gain, lags, delay=delay), h)
    ps = dp.new_state(u_init)
    pv = np.zeros(n_max)
    cv = np.zeros(n_max)
    ph = np.zeros(n_max, dtype=np.int8)
    n = run_simulation(
        blk.st, blk.tp, blk.pp, blk.ps,
        *dp.kernel_args(ps),
        np.random.default_rng(seed), noise_std, signal_tuple(sample_time=h),
        np.array([u_init, u_init]), spike_generator(seed), n_max + 1, 0.0, gain * u_init, u_init,
        start_scan, post_scans, n_max, pv, cv, ph, np.array([0, n_max]),
    )
    return blk, n, pv[:n], cv[:n], ph[:n]


_RUNS = {}


def plant1_run(profile="short"):
    """Plant 1 with the default settings (the short profile), or in the paper profile."""
    if profile not in _RUNS:
        _RUNS[profile] = run_plant(tuner=TunerSettings(sample_time=H, relay_amplitude=B,
                                                       profile=profile))
    return _RUNS[profile]


SHORT_ORDER = [Phase.IDLE, Phase.FREEZE, Phase.GAIN_PRETEST, Phase.DEAD_TIME, Phase.RELAY1,
               Phase.COMPUTE, Phase.FIT, Phase.TUNE, Phase.IDLE]  # (the record needs no relay2)
PAPER_ORDER = [Phase.IDLE, Phase.FREEZE, Phase.GAIN_PRETEST, Phase.DEAD_TIME, Phase.RELAY1,
               Phase.SAT_RELAY1, Phase.RELAY2, Phase.SAT_RELAY2, Phase.COMPUTE, Phase.REFINE,
               Phase.FIT, Phase.TUNE, Phase.IDLE]


@pytest.mark.parametrize("profile, expected", [("short", SHORT_ORDER), ("paper", PAPER_ORDER)])
def test_plant1_test_completes_in_auto_with_the_new_settings(profile, expected):
    blk, n, pv, cv, ph = plant1_run(profile)
    s = blk.s
    assert s["done"] == 1 and s["error"] == 0 and s["error_id"] == ErrorId.NONE
    assert s["busy"] == 0 and s["mode"] == Mode.AUTO and s["phase"] == Phase.IDLE
    assert s["warnings"] == 0
    assert blk.pid() == (s["new_kp"], s["new_ti"], s["new_td"])
    assert (s["old_kp"], s["old_ti"], s["old_td"]) == (0.5, 10.0, 0.0)
    assert blk.pid() != (0.5, 10.0, 0.0)
    # every phase of the profile was run, in order
    order = [p for i, p in enumerate(ph) if i == 0 or ph[i - 1] != p]
    assert order == expected
    for p in expected[1:-1]:
        assert s["phase_end"][p] >= s["phase_start"][p] >= 0.0


def test_plant1_short_profile_identification_is_accurate():
    s = plant1_run()[0].s
    assert s["K"] == pytest.approx(2.0, rel=1e-6)
    assert s["dead_time"] == pytest.approx(3.0, abs=1e-9)
    assert s["pretest_predicted"] == 1
    # the relay period's frequency (describing-function estimate, no saturation relay); the
    # step and the relay cycles explain the record, so there is no second experiment
    assert s["omega1"] == pytest.approx(0.387816, rel=3e-3)
    assert s["second_skipped"] == 1 and math.isnan(s["omega2"])
    # the record fit tunes: exact
    assert s["model_used"] == Candidate.RECORD_FIT
    assert (s["fK"], s["ftheta"]) == (pytest.approx(2.0, rel=1e-5), pytest.approx(3.0, abs=1e-3))
    assert (s["fa"], s["fb"]) == (pytest.approx(20.0, rel=1e-3), pytest.approx(12.0, rel=1e-3))
    assert blk_pid(s) == pytest.approx((1.0, 12.0, 20.0 / 12.0), rel=1e-3)


def test_plant1_identification_is_accurate():
    s = plant1_run("paper")[0].s
    assert s["K"] == pytest.approx(2.0, rel=1e-6)
    assert s["dead_time"] == pytest.approx(3.0, abs=1e-9)
    assert s["omega1"] == pytest.approx(0.387816, rel=3e-3)
    assert s["omega2"] == pytest.approx(0.131322, rel=6e-3)
    assert s["refined"] == 1
    assert s["rT1"] == pytest.approx(10.0, rel=3e-3)
    assert s["rT2"] == pytest.approx(2.0, rel=3e-3)
    # SIMC of the true model: Kp = 1, Ti = 12, Td = 20/12
    assert blk_pid(s) == pytest.approx((1.0, 12.0, 20.0 / 12.0), rel=5e-3)


def blk_pid(s):
    return float(s["new_kp"]), float(s["new_ti"]), float(s["new_td"])


def test_plant1_output_during_the_test_is_u0_plus_the_relay():
    blk, n, pv, cv, ph = plant1_run()
    u0 = blk.s["u0"]
    assert u0 == pytest.approx(1.0, abs=1e-9)  # the loop was at rest before the start
    testing = ph != Phase.IDLE
    assert np.all(np.abs(cv[testing] - u0) <= B * (1.0 + 1e-12))
    assert np.all(cv[ph == Phase.FREEZE] == u0)
    relay1 = np.nonzero(ph == Phase.RELAY1)[0]
    # (the trace holds the phase after each scan: the entry scan still outputs u0)
    assert cv[relay1[0]] == u0
    assert np.all(np.abs(np.abs(cv[relay1[1:]] - u0) - B) < 1e-12)
    assert np.all(np.isfinite(cv)) and np.all(np.abs(cv) <= 10.0)


def test_plant1_return_to_auto_is_bumpless_and_start_held_does_not_restart():
    blk, n, pv, cv, ph = plant1_run()
    u0 = blk.s["u0"]
    # the trace holds the phase after each scan: the scan that runs the tune phase and
    # finishes the test is the first one traced idle again
    finish = int(np.nonzero(ph != Phase.IDLE)[0][-1]) + 1
    assert cv[finish] == u0
    # the automatic outputs move by the PID's own reaction to pv's moves and nothing more: no
    # jump from the hand-back (pv is still settling from the relay's last switches)
    kp, ti, td = blk.pid()
    tf = td / 10.0  # the derivative filter of the block's default N
    dpv = np.abs(np.diff(pv[finish - 1:finish + 51]))
    e = np.abs(2.0 - pv[finish + 1:finish + 51])  # (setpoint K u0 = 2)
    reaction = kp * (dpv[1:] + H / ti * e + 2.0 * td / (tf + H) * np.maximum(dpv[1:], dpv[:-1]))
    assert np.all(np.abs(np.diff(cv[finish:finish + 51])) <= reaction + 1e-12)
    # start stays high for post_scans after the test: no restart
    assert n == finish + 1 + 500
    assert np.all(ph[finish:] == Phase.IDLE)
    assert blk.s["done"] == 1 and blk.s["busy"] == 0
    assert blk.s["tune_scans"] == finish - 100  # counted from the start scan (100)


def test_reverse_acting_plant_completes_with_a_negative_gain():
    blk, n, pv, cv, ph = run_plant(gain=-2.0)
    s = blk.s
    assert s["done"] == 1 and s["error"] == 0
    assert s["K"] == pytest.approx(-2.0, rel=1e-6)
    assert s["new_kp"] < 0.0
    assert blk_pid(s) == pytest.approx((-1.0, 12.0, 20.0 / 12.0), rel=5e-3)


def test_plant1_at_a_sample_time_of_20_ms_completes():
    # at h = 0.02 s the freeze sees float rounding (1e-16) of the plant's output: no noise
    blk, n, pv, cv, ph = run_plant(h=0.02, n_max=100_000)
    s = blk.s
    assert s["error_id"] == ErrorId.NONE and s["done"] == 1
    assert s["dead_time"] == pytest.approx(3.0, abs=0.021)
    assert s["model_used"] == Candidate.RECORD_FIT
    assert time_constants(s["fa"], s["fb"])[0] == pytest.approx(10.0, rel=5e-3)


_NOISY = {}


def noisy_plant1_run():
    if "p1" not in _NOISY:
        _NOISY["p1"] = run_plant(noise_std=1e-3, seed=11, n_max=300_000)
    return _NOISY["p1"]


def test_noisy_plant1_test_completes_with_the_dead_time_fitted_to_the_record():
    # pv noise of 1e-3 (0.5 % of the pretest step |K B| = 0.2)
    blk, n, pv, cv, ph = noisy_plant1_run()
    s = blk.s
    assert s["done"] == 1 and s["error_id"] == ErrorId.NONE
    assert s["noise_std"] == pytest.approx(1e-3, rel=0.1)
    # the threshold detector is late in the noise; the fit to the record is not. The step
    # and the relay cycles explain the record to its noise floor: no second experiment
    assert s["dead_time"] > 3.0
    assert s["second_skipped"] == 1 and s["model_used"] == Candidate.RECORD_FIT
    assert s["ftheta"] == pytest.approx(3.0, abs=0.05)
    assert s["fK"] == pytest.approx(2.0, rel=0.01)
    assert s["K_pretest"] == pytest.approx(2.0, rel=0.02)
    t1, t2 = time_constants(s["fa"], s["fb"])
    assert t1 == pytest.approx(10.0, rel=0.03)
    assert t2 == pytest.approx(2.0, rel=0.05)
    assert blk_pid(s) == pytest.approx((1.0, 12.0, 20.0 / 12.0), rel=0.03)


def test_noisy_plant1_output_is_u0_plus_the_relay_and_u0_the_integral_term():
    blk, n, pv, cv, ph = noisy_plant1_run()
    s = blk.s
    testing = ph != Phase.IDLE
    # start at scan 100: u0 is the PID's integral term after scan 99, i.e. the last output less
    # its proportional part Kp e (which carries the noise of the last sample), plus that
    # scan's integration Kp h/Ti e
    e = 2.0 - pv[99]
    assert s["u0"] == pytest.approx(cv[99] - 0.5 * e + 0.5 * H / 10.0 * e, abs=1e-12)
    assert abs(s["u0"] - cv[99]) > 1e-5
    assert s["u0"] == pytest.approx(1.0, abs=2e-3)
    assert np.all(cv[ph == Phase.FREEZE] == s["u0"])
    assert np.all(np.abs(cv[testing] - s["u0"]) <= B * (1.0 + 1e-12) + abs(s["u_bias"]))


def test_test_near_the_upper_output_limit_is_refused_or_still_accurate():
    # u0 = 1.0 with out_max = 1.07: a +B relay step does not fit, only the -B one does.
    # The limit cycles then run a relay of u0 +- B; if the block accepts the test, the clipped
    # upper half must not distort the measurements (Ku1 about 2.37 as with the full relay).
    ref = plant1_run()[0].s
    blk, n, pv, cv, ph = run_plant(out_max=1.07)
    s = blk.s
    if s["error"] == 1:
        assert s["error_id"] == ErrorId.OUTPUT_LIMITS
        return
    assert s["done"] == 1
    assert s["Ku1"] == pytest.approx(ref["Ku1"], rel=0.01)
    assert s["high_order"] == 0
    assert s["rT1"] == pytest.approx(10.0, rel=3e-3)


def test_abort_mid_limit_cycle_restores_u0_and_settings():
    # Python loop with the plant: abort during the first relay cycle
    blk = Block(TunerSettings(sample_time=H, relay_amplitude=B),
                PidSettings(kp=0.5, ti=10.0, out_min=-10.0, out_max=10.0))
    dp = discretize(PlantSpec.from_factored(2.0, (10.0, 2.0), delay=3.0), H)
    ps = dp.new_state(1.0)
    aborted_at = None
    for k in range(200_000):
        y = output(dp, ps)
        abort = blk.s["phase"] == Phase.RELAY1 and blk.s["phase_scans"] > 500
        cv = blk.scan(y, 2.0, Mode.MANUAL if k == 0 else Mode.AUTO, start=k >= 10, abort=abort,
                      manual=1.0)
        if abort:
            aborted_at = k
            break
        advance(dp, ps, cv)
    assert aborted_at is not None
    s = blk.s
    assert s["error_id"] == ErrorId.ABORTED and s["mode"] == Mode.AUTO
    assert cv == s["u0"] == pytest.approx(1.0, abs=1e-9)
    assert blk.pid() == (0.5, 10.0, 0.0)
    assert math.isfinite(s["K"]) and math.isfinite(s["dead_time"])  # measured so far


@pytest.mark.parametrize("seed", [5, 9])
def test_noisy_refinement_converges_when_the_amplitude_dead_time_jitters(seed):
    # plant 1, noise 1 % of |K B|: the amplitude-matched dead time of these seeds jitters by 1e-3 s
    from scan_cycle.config import parse_config
    from scan_cycle.experiment import run_experiment

    cfg = parse_config(
        "[plant]\nnum = [2.0]\nden = [20.0, 12.0, 1.0]\ndelay = 3.0\n"
        f"noise_std = 0.002\nseed = {seed}\n[autotune]\nrelay_amplitude = 0.1\n"
        'profile = "paper"\n'  # (the short profile needs no refinement here: no relay2)
    )
    r = run_experiment(cfg, quality=False).result
    assert r.status == "done"
    assert r.model_refined is not None
    assert r.refine_iterations < cfg.tuner.refine_max_iter
    m = r.model_refined
    assert m.theta == pytest.approx(3.0, abs=0.05)
    assert m.T1 == pytest.approx(10.0, rel=0.05)
    assert m.T2 == pytest.approx(2.0, rel=0.05)


@pytest.mark.parametrize(
    "gain, lags, delay, h",
    [
        (2.0, (10.0, 2.0), 3.0, 0.2),  # plant 1: the mismatch is seen, the pretest dead time kept
        (1.0, (2.0, 1.0), 10.0, 0.01),  # delay-dominant SOPDT: the same
        (1.0, (2.0, 2.0, 2.0, 2.0), 1.0, 0.01),  # high order: the rule sets the dead time
    ],
)
def test_high_order_warning_says_what_theta_source_says(gain, lags, delay, h):
    # the warning claims the dead time follows the limit-cycle rule: it is raised exactly
    # when theta_source says so (it used to follow the mismatch alone, also when the rule
    # kept the pretest dead time)
    tuner = TunerSettings(sample_time=h, relay_amplitude=B, profile="paper")
    blk, *_ = run_plant(gain=gain, lags=lags, delay=delay, h=h, n_max=400_000, tuner=tuner)
    s = blk.s
    assert s["done"] == 1, ErrorId._fields[s["error_id"]]
    assert s["high_order"] == 1  # the relay-cycle amplitude mismatch was seen in all three
    from_rule = THETA_SOURCES[s["theta_source"]] in ("limit_cycle", "critical_cap")
    assert bool(s["warnings"] & WarningBit.HIGH_ORDER) == from_rule
    assert from_rule == (len(lags) > 2)


# --- held scans ------------------------------------------------------------------------------


@pytest.mark.parametrize("decim", [1, 2, 4])
@pytest.mark.parametrize("held", [1, 3, 10])
@pytest.mark.parametrize("offset", [0, 1, 3])
def test_held_scans_are_corrected_exactly_under_a_constant_curvature(decim, held, offset):
    """pv = 1 + 0.3 k - 0.02 k^2 at scan k; the held scans' substitutes continue the last
    slope; the next fresh pv's correction gives the block record of the true pv, in the
    running block and in the closed ones."""
    def pv(k):
        return 1.0 + 0.3 * k - 0.02 * k * k

    last_fresh = 20 + offset
    records = []
    for substitute in (True, False):
        st = new_record(TUNER_STATE)[0]
        oe_record_reset(st.oe_info)
        st.oe_info[OE_DECIM] = decim
        for k in range(last_fresh + held + 1):  # up to the scan before the fresh one
            y = pv(k)
            if substitute and k > last_fresh:  # held: the last fresh pv along its last slope
                y = pv(last_fresh) + (pv(last_fresh) - pv(last_fresh - 1)) * (k - last_fresh)
            oe_record_sample(st.oe_u, st.oe_y, st.oe_info, 0.0, y)
        records.append(st)
    held_st, true_st = records
    fresh = pv(last_fresh + held + 1)
    slope = pv(last_fresh) - pv(last_fresh - 1)
    held_st.bridge_scans = held
    held_st.bridge_error = fresh - (pv(last_fresh) + slope * (held + 1))
    assert held_st.bridge_error != 0.0
    n = int(true_st.oe_info[OE_COUNT])

    def off():
        return (np.abs(held_st.oe_y[:n] - true_st.oe_y[:n]).max()
                + abs(held_st.oe_info[OE_YSUM] - true_st.oe_info[OE_YSUM]))

    assert off() > 1e-6  # the substitutes were off
    _correct_block_record(held_st, held_st.oe_y, held_st.oe_info, OE_COUNT, OE_DECIM,
                          OE_YSUM, OE_N)
    assert off() < 1e-12
