"""Property tests of the scan step: whatever the inputs and parameters, the kernel never
raises, cv stays finite and within its limits, the state stays valid, an abort restores u0
and the old PID settings, and exactly the invalid parameter values refuse a test."""

import copy
import math
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from autotuner.block import scan_step
from autotuner.enums import N_PHASES, ErrorId, Mode, Phase
from autotuner.records import PID_STATE, TUNER_STATE, new_record
from autotuner.settings import PidSettings, TunerSettings
from autotuner.tuning import RULE_NAMES
from plant_sim.kernel import advance, output
from plant_sim.model import PlantSpec, discretize

H = 0.01
U0 = 1.0
SP = 2.0 * U0

pv_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=SP - 1.0, max_value=SP + 1.0),
    st.just(SP),
)
scan_inputs = st.tuples(
    pv_values,  # pv
    st.one_of(st.just(SP), st.floats(allow_nan=True, allow_infinity=True)),  # sp
    st.sampled_from([Mode.MANUAL, Mode.AUTO, 7, -1]),  # mode request (some invalid)
    st.booleans(),  # start
    st.booleans(),  # abort
    st.one_of(st.just(U0), st.floats(allow_nan=True, allow_infinity=True)),  # manual value
    st.booleans(),  # pv fresh
)


@lru_cache(maxsize=1)
def phase_snapshots():
    """Block records at the first scan of each phase of a real test on paper plant 1 (the
    paper profile: it runs every phase)."""
    tp = TunerSettings(sample_time=H, relay_amplitude=0.1, refine_max_iter=3,
                       profile="paper").to_record()
    pp = PidSettings(kp=0.5, ti=10.0, out_min=-10.0, out_max=10.0).to_record()
    s = new_record(TUNER_STATE)
    ps = new_record(PID_STATE)
    dp = discretize(PlantSpec.from_factored(2.0, (10.0, 2.0), delay=3.0), H)
    x = dp.new_state(U0)
    snaps = {}
    for k in range(200_000):
        y = output(dp, x)
        cv = scan_step(s, tp, pp, ps, y, SP, Mode.MANUAL if k == 0 else Mode.AUTO, k >= 5,
                       False, U0, True)
        ph = int(s[0]["phase"])
        if ph not in snaps and s[0]["busy"] == 1:
            snaps[ph] = (s.copy(), ps.copy(), pp.copy(), (x.x.copy(), x.ring.copy(),
                                                          x.head.copy()))
        if k > 5 and s[0]["busy"] == 0:
            break
        advance(dp, x, cv)
    return tp, snaps


def check_invariants(s, pp, cv):
    st0 = s[0]
    assert math.isfinite(cv)
    assert pp[0]["out_min"] <= cv <= pp[0]["out_max"]
    assert 0 <= st0["phase"] < N_PHASES
    assert st0["mode"] in (Mode.MANUAL, Mode.AUTO, Mode.TUNING)
    assert (st0["busy"] == 1) == (st0["mode"] == Mode.TUNING)
    assert st0["error_id"] >= 0
    if st0["busy"] == 0:
        assert st0["phase"] == Phase.IDLE


def run_sequence(s, ps, pp, tp, inputs):
    for pv, sp, mode, start, abort, manual, fresh in inputs:
        was_busy = s[0]["busy"] == 1
        old = (s[0]["old_kp"], s[0]["old_ti"], s[0]["old_td"])
        cv = scan_step(s, tp, pp, ps, pv, sp, mode, start, abort, manual, fresh)
        check_invariants(s, pp, cv)
        if was_busy and s[0]["busy"] == 0 and s[0]["error"] == 1:
            # any abort: u0 back on the output and the old settings restored
            assert cv == min(max(s[0]["u0"], pp[0]["out_min"]), pp[0]["out_max"])
            assert (pp[0]["kp"], pp[0]["ti"], pp[0]["td"]) == old


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inputs=st.lists(scan_inputs, min_size=1, max_size=60),
       amplitude=st.floats(min_value=1e-3, max_value=5.0),
       hysteresis=st.floats(min_value=0.0, max_value=1.0),
       out_max=st.floats(min_value=-5.0, max_value=50.0))
def test_random_inputs_from_a_fresh_block(inputs, amplitude, hysteresis, out_max):
    tp = TunerSettings(sample_time=H, relay_amplitude=amplitude, relay_hysteresis=hysteresis,
                       freeze_time=0.05).to_record()
    pp = PidSettings(kp=0.5, ti=10.0, td=1.0, out_min=-10.0, out_max=max(out_max, -9.0))
    pp = pp.to_record()
    run_sequence(new_record(TUNER_STATE), new_record(PID_STATE), pp, tp, inputs)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(phase=st.sampled_from(list(range(Phase.FREEZE, Phase.TUNE + 1))),
       inputs=st.lists(scan_inputs, min_size=1, max_size=40))
def test_random_inputs_in_every_phase(phase, inputs):
    tp, snaps = phase_snapshots()
    s, ps, pp = (a.copy() for a in snaps[phase][:3])  # every phase has one (test below)
    run_sequence(s, ps, pp, tp, inputs)


FLOAT_FIELDS = ["sample_time", "relay_amplitude", "steady_tol", "period_tol", "sat_slope_factor"]
INT_FIELDS = ["max_cycles", "min_cycles", "rule"]
FLOAT_EDGES = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-300, 0.5, 1.0, 1.15, 1e300]
INT_EDGES = [-1, 0, 1, 2, 3, 4, 40, 41, 2**40]  # around the bounds of min/max_cycles and rule


def check_parameter_value(field, value):
    """A test started with ``field`` of the tuner record set to ``value``: an invalid value
    refuses it (parameter_invalid, not busy), a valid one never does, and no scan raises."""
    tp = TunerSettings(sample_time=H).to_record()
    tp[0][field] = value
    pp = PidSettings(out_min=-10.0, out_max=10.0).to_record()
    s = new_record(TUNER_STATE)
    ps = new_record(PID_STATE)
    for k in range(5):
        cv = scan_step(s, tp, pp, ps, SP, SP, Mode.AUTO, k >= 1, False, U0, True)
        check_invariants(s, pp, cv)
    valid = (tp[0]["sample_time"] > 0 and tp[0]["relay_amplitude"] > 0
             and tp[0]["steady_tol"] > 0 and tp[0]["period_tol"] > 0
             and tp[0]["max_cycles"] > tp[0]["min_cycles"] >= 2
             and tp[0]["sat_slope_factor"] > 1 and 0 <= tp[0]["rule"] < len(RULE_NAMES)
             and all(np.isfinite([tp[0][f] for f in FLOAT_FIELDS])))
    refused = s[0]["error_id"] == ErrorId.PARAMETER_INVALID
    assert refused == (not valid), (field, value, tp[0][field])
    if refused:
        assert s[0]["busy"] == 0


@pytest.mark.parametrize(
    "field, value",
    [(f, v) for f in FLOAT_FIELDS for v in FLOAT_EDGES + INT_EDGES]
    + [(f, v) for f in INT_FIELDS for v in INT_EDGES + [0.5, 2.5, -0.5, 1e-300]],
)
def test_edge_parameter_values_refuse_exactly_the_invalid_tests(field, value):
    check_parameter_value(field, value)


@settings(max_examples=100, deadline=None)
@given(field=st.sampled_from(FLOAT_FIELDS + INT_FIELDS),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                       st.integers(min_value=-2**40, max_value=2**40)))
def test_random_parameter_values_refuse_exactly_the_invalid_tests(field, value):
    if field in INT_FIELDS:
        # NaN, infinity or beyond int64 fits no integer field: no record holds it
        assume(isinstance(value, int) or abs(value) < 2.0**63)
    check_parameter_value(field, value)


def test_snapshots_cover_the_phases():
    _, snaps = phase_snapshots()
    assert set(range(Phase.FREEZE, Phase.TUNE + 1)) <= set(snaps)
    assert copy.deepcopy(snaps)  # records are plain arrays
