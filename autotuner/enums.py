"""Integer enums of the function block, readable in jitted code and in Python.

Each enum is a NamedTuple instance: numba freezes it as a compile-time constant, so
``Phase.RELAY1`` costs nothing inside a kernel.
"""

from typing import NamedTuple


class _Mode(NamedTuple):
    MANUAL: int = 0
    AUTO: int = 1
    TUNING: int = 2


Mode = _Mode()
MODE_NAMES = ("manual", "auto", "tuning")


class _Phase(NamedTuple):
    IDLE: int = 0
    FREEZE: int = 1
    GAIN_PRETEST: int = 2
    DEAD_TIME: int = 3
    RELAY1: int = 4
    SAT_RELAY1: int = 5
    RELAY2: int = 6
    SAT_RELAY2: int = 7
    COMPUTE: int = 8
    REFINE: int = 9
    TUNE: int = 10


Phase = _Phase()
PHASE_NAMES = (
    "idle",
    "freeze",
    "gain_pretest",
    "dead_time",
    "relay1",
    "sat_relay1",
    "relay2",
    "sat_relay2",
    "compute",
    "refine",
    "tune",
)
N_PHASES = len(PHASE_NAMES)


class _ErrorId(NamedTuple):
    NONE: int = 0
    PARAMETER_INVALID: int = 1
    PV_NOT_FINITE: int = 2
    ABORTED: int = 3
    NO_STEADY_STATE: int = 4
    NO_RESPONSE: int = 5
    NO_OSCILLATION: int = 6
    MEASUREMENTS_INCONSISTENT: int = 7
    OUTPUT_LIMITS: int = 8


ErrorId = _ErrorId()
ERROR_NAMES = (
    "none",
    "parameter_invalid",
    "pv_not_finite",
    "aborted",
    "no_steady_state",
    "no_response",
    "no_oscillation",
    "measurements_inconsistent",
    "output_limits",
)
ERROR_MESSAGES = (
    "no error",
    "a tuning parameter is invalid",
    "the process value is not a finite number",
    "the test was aborted by command or manual override",
    "the process value did not settle in the gain pretest in time",
    "the process did not respond to the relay step in time (dead time not found)",
    "the relay did not produce a converged limit cycle in time",
    "the measurements give no valid model (a or b not positive)",
    "the relay step does not fit inside the output limits",
)


class _ModelForm(NamedTuple):
    NONE: int = 0
    OVERDAMPED: int = 1
    CRITICAL: int = 2
    UNDERDAMPED: int = 3


ModelForm = _ModelForm()
MODEL_FORM_NAMES = ("none", "overdamped", "critically_damped", "underdamped")


class _WarningBit(NamedTuple):
    """Warning bits (a test that completes may still carry these)."""

    REFINE_NOT_CONVERGED: int = 1
    UNDERDAMPED: int = 2


WarningBit = _WarningBit()
WARNING_NAMES = {1: "refine_not_converged", 2: "underdamped"}
WARNING_MESSAGES = {
    1: "the model refinement did not converge; the closed-form model is used",
    2: "the identified model is underdamped (b^2 < 4a); it is reported in the damped form",
}
