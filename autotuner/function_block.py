"""Python facade of the function block: validated settings in, one jitted scan per call.

    fb = FunctionBlock(TunerSettings(relay_amplitude=0.1), PidSettings(kp=1.0, ti=10.0))
    cv = fb.scan(pv, sp, mode=Mode.AUTO, start=True)
    fb.phase, fb.busy, fb.done, fb.error_id, fb.result()

The records (``state``, ``tuner_params``, ``pid_params``, ``pid_state``) are public so a
jitted loop can run the same block.
"""

import math
import operator

import numpy as np
from numba import typeof, types

from .block import _abort, scan_step
from .enums import ERROR_MESSAGES, ERROR_NAMES, Mode
from .jit import jit
from .records import PID_STATE, TUNER_STATE, new_record
from .result import TuneResult, read_result
from .settings import PidSettings, TunerSettings

_SCALARS = (types.float64, types.float64, types.int64, types.boolean, types.boolean,
            types.float64, types.boolean)  # pv, sp, mode, start, abort, manual_value, pv_fresh


_COMPILED_SCANS: dict = {}


@jit
def fault_step(state, tuner_params, pid_params, pid_state, error_id):
    """End the test with error_id from outside the scan (the process I/O failed): a running
    test aborts through the block's own abort (u0 and the old settings back, the mode before
    the test); a test not yet started cannot run and reports the error; a test that has
    ended keeps its result. Returns cv."""
    st, tp, pp, ps = state[0], tuner_params[0], pid_params[0], pid_state[0]
    if st.mode == Mode.TUNING:
        _abort(st, pp, ps, ps.pv_prev, st.sp0, tp.sample_time, error_id)
    elif st.done == 0 and st.error == 0:
        st.error = 1
        st.error_id = error_id
    return st.cv


def _compiled_scan(records: tuple):
    """scan_step compiled (or loaded) for these records' numba types and FunctionBlock.scan's
    converted scalars, kept per signature. Called directly it skips numba's type dispatch of
    every call, which for the four record arguments costs about 10 us (the scan itself well
    under 1 us); typing the records here once costs about 1 ms. With numba's JIT disabled,
    scan_step itself."""
    if not hasattr(scan_step, "compile"):
        return scan_step
    sig = tuple(typeof(r) for r in records) + _SCALARS
    if sig not in _COMPILED_SCANS:
        _COMPILED_SCANS[sig] = scan_step.compile(sig)
    return _COMPILED_SCANS[sig]


class FunctionBlock:
    """One autotuner + PID function block (state kept between scans)."""

    def __init__(self, tuner: TunerSettings, pid: PidSettings):
        self.tuner = tuner
        self.state = new_record(TUNER_STATE)
        self.tuner_params = tuner.to_record()
        self.pid_params = pid.to_record()
        self.pid_state = new_record(PID_STATE)
        self._bound = None  # (records, their compiled scan), bound at the first scan

    def scan(
        self,
        pv: float,
        sp: float,
        mode: int = Mode.AUTO,
        start: bool = False,
        abort: bool = False,
        manual_value: float = 0.0,
        pv_fresh: bool = True,
    ) -> float:
        """One scan; returns cv. Non-finite pv/sp are handled by the block (never raise);
        pv_fresh false marks a scan without a new measurement (during a test the phase runs on
        the last fresh pv extrapolated; outside one the PID output is held)."""
        if mode not in (Mode.MANUAL, Mode.AUTO):
            raise ValueError(f"mode must be Mode.MANUAL or Mode.AUTO, got {mode!r}")
        records = (self.state, self.tuner_params, self.pid_params, self.pid_state)
        if self._bound is None:
            self._bound = records, _compiled_scan(records)
        bound, scan = self._bound
        # the compiled scan reads its records by their types' layout: records other than the
        # ones it was bound to (reassigned attributes) go through numba's checked dispatch
        if not all(map(operator.is_, records, bound)):
            scan = scan_step
        return scan(*records, float(pv), float(sp), int(mode), bool(start), bool(abort),
                    float(manual_value), bool(pv_fresh))

    def fault(self, error_id: int) -> float:
        """End the test with error_id (e.g. ErrorId.IO_FAULT when the bus fails); returns cv,
        u0 when a running test was aborted. See fault_step."""
        return fault_step(self.state, self.tuner_params, self.pid_params, self.pid_state,
                          int(error_id))

    def settle(self, cv: float, sp: float) -> None:
        """Start as a loop already settled in automatic: output cv, pv at the setpoint sp."""
        st, ps = self.state[0], self.pid_state[0]
        st["initialized"] = 1
        st["mode"] = Mode.AUTO
        st["cv"] = cv
        ps["integral"] = cv
        ps["dterm"] = 0.0
        ps["pv_prev"] = sp
        ps["initialized"] = 1

    def _field(self, name: str):
        # through a plain ndarray view: a recarray's field look-up costs five times more
        return self.state.view(np.ndarray)[name][0]

    @property
    def phase(self) -> int:
        return int(self._field("phase"))

    @property
    def mode(self) -> int:
        return int(self._field("mode"))

    @property
    def busy(self) -> bool:
        return bool(self._field("busy"))

    @property
    def done(self) -> bool:
        return bool(self._field("done"))

    @property
    def error_id(self) -> int:
        return int(self._field("error_id"))

    @property
    def error_message(self) -> str:
        return f"{ERROR_NAMES[self.error_id]}: {ERROR_MESSAGES[self.error_id]}"

    @property
    def pid_settings(self) -> dict:
        p = self.pid_params[0]
        return {k: float(p[k]) if math.isfinite(p[k]) else None for k in ("kp", "ti", "td")}

    def result(self) -> TuneResult:
        return read_result(self.state, self.tuner.rule, self.tuner.tune_from_refined,
                           self.tuner.record_fit, self.tuner.profile)
