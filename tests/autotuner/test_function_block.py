"""The Python facade: FunctionBlock.scan calls the compiled scan bound to its records and
gives exactly what the kernel gives; other records go through numba's checked dispatch."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba.core.errors import TypingError

from autotuner.block import scan_step
from autotuner.enums import Mode, Phase
from autotuner.function_block import FunctionBlock
from autotuner.records import PID_STATE
from autotuner.settings import PidSettings, TunerSettings
from plant_sim.kernel import advance, output
from plant_sim.model import PlantSpec, discretize

ROOT = Path(__file__).resolve().parents[2]
H = 0.01
U0 = 1.0
SP = 2.0


def new_block():
    fb = FunctionBlock(TunerSettings(sample_time=H, relay_amplitude=0.1),
                       PidSettings(kp=0.5, ti=10.0, out_min=-10.0, out_max=10.0))
    fb.settle(U0, SP)
    return fb


def test_scan_equals_the_kernel_on_copies_of_the_records_through_a_test():
    """Plant 1 in closed loop into the relay phase: the facade and scan_step on copies of the
    same records give the same outputs and the same records, bit for bit."""
    fb = new_block()
    records = [r.copy() for r in (fb.state, fb.tuner_params, fb.pid_params, fb.pid_state)]
    dp = discretize(PlantSpec.from_factored(2.0, (10.0, 2.0), delay=3.0), H)
    x_fb, x_k = dp.new_state(U0), dp.new_state(U0)
    phases = set()
    for k in range(8_000):
        cv_fb = fb.scan(output(dp, x_fb), SP, Mode.AUTO, start=k >= 5, manual_value=U0)
        cv_k = scan_step(*records, output(dp, x_k), SP, Mode.AUTO, k >= 5, False, U0, True)
        assert cv_fb == cv_k, k
        advance(dp, x_fb, cv_fb)
        advance(dp, x_k, cv_k)
        phases.add(int(fb.phase))
    assert Phase.RELAY1 in phases  # the test got past the pretest
    mine = (fb.state, fb.tuner_params, fb.pid_params, fb.pid_state)
    for facade, kernels in zip(mine, records, strict=True):
        assert facade.tobytes() == kernels.tobytes()


def test_a_record_of_another_layout_is_refused_by_the_checked_dispatch():
    """After the first scan binds the compiled scan, a pid_state of another layout is not read
    by the bound layout: numba types it and refuses a record without the fields it needs."""
    fb = new_block()
    fb.scan(SP, SP)
    fb.pid_state = np.zeros(1, dtype=[("integral", "f8")]).view(np.recarray)
    with pytest.raises((TypingError, KeyError)):  # numba's typing: no field 'initialized'
        fb.scan(SP, SP)


def test_a_reassigned_record_of_the_same_layout_is_the_one_scanned():
    fb = new_block()
    fb.scan(SP, SP)
    old = fb.pid_state
    before = old.tobytes()
    fb.pid_state = np.zeros(1, dtype=PID_STATE).view(np.recarray)
    fb.scan(SP + 0.5, SP)
    assert old.tobytes() == before
    assert fb.pid_state[0]["pv_prev"] == SP + 0.5


def test_scan_runs_with_numba_disabled():
    code = ("from autotuner.function_block import FunctionBlock\n"
            "from autotuner.settings import PidSettings, TunerSettings\n"
            "fb = FunctionBlock(TunerSettings(), PidSettings(kp=0.5, ti=10.0))\n"
            "fb.settle(1.0, 2.0)\n"
            "print(fb.scan(2.0, 2.0))\n")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert float(out.stdout) == pytest.approx(1.0)
