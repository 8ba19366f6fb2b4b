"""Python facade of the function block: validated settings in, one jitted scan per call.

    fb = FunctionBlock(TunerSettings(relay_amplitude=0.1), PidSettings(kp=1.0, ti=10.0))
    cv = fb.scan(pv, sp, mode=Mode.AUTO, start=True)
    fb.phase, fb.busy, fb.done, fb.error_id, fb.result()

The records (``state``, ``tuner_params``, ``pid_params``, ``pid_state``) are public so a
jitted loop can run the same block.
"""

import math

from .block import scan_step
from .enums import ERROR_MESSAGES, ERROR_NAMES, Mode
from .records import PID_STATE, TUNER_STATE, new_record
from .result import TuneResult, read_result
from .settings import PidSettings, TunerSettings


class FunctionBlock:
    """One autotuner + PID function block (state kept between scans)."""

    def __init__(self, tuner: TunerSettings, pid: PidSettings):
        self.tuner = tuner
        self.state = new_record(TUNER_STATE)
        self.tuner_params = tuner.to_record()
        self.pid_params = pid.to_record()
        self.pid_state = new_record(PID_STATE)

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
        pv_fresh false marks a scan without a new measurement (the output is held)."""
        if mode not in (Mode.MANUAL, Mode.AUTO):
            raise ValueError(f"mode must be Mode.MANUAL or Mode.AUTO, got {mode!r}")
        return scan_step(
            self.state,
            self.tuner_params,
            self.pid_params,
            self.pid_state,
            float(pv),
            float(sp),
            int(mode),
            bool(start),
            bool(abort),
            float(manual_value),
            bool(pv_fresh),
        )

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
        return self.state[0][name]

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
        return read_result(self.state, self.tuner.rule, self.tuner.tune_from_refined)
