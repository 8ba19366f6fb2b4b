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
    FIT: int = 10
    TUNE: int = 11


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
    "fit",
    "tune",
)
N_PHASES = len(PHASE_NAMES)


class _Profile(NamedTuple):
    SHORT: int = 0  # each cycle phase ends once its cycles are known well enough; no
    # saturation relays (the refinement and the record fit hold their information)
    PAPER: int = 1  # the paper's sequence: cycles converged to period_tol, saturation relays


Profile = _Profile()
PROFILE_NAMES = ("short", "paper")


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
    SETPOINT_CHANGED: int = 9
    PV_OUT_OF_BAND: int = 10
    MANUAL_OVERRIDE: int = 11
    NOT_CONVERGING: int = 12
    AMPLITUDE_TOO_LARGE: int = 13
    STALE_INPUT: int = 14
    PLANT_NOT_STABLE: int = 15
    LOAD_DISTURBANCE: int = 16
    IO_FAULT: int = 17
    SAMPLE_TIME_TOO_COARSE: int = 18
    PLANT_INTEGRATING: int = 19
    DRIFT: int = 20
    ACTUATOR_LIMITED: int = 21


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
    "setpoint_changed",
    "pv_out_of_band",
    "manual_override",
    "not_converging",
    "amplitude_too_large",
    "stale_input",
    "plant_not_stable",
    "load_disturbance",
    "io_fault",
    "sample_time_too_coarse",
    "plant_integrating",
    "drift",
    "actuator_limited",
)
ERROR_MESSAGES = (
    "no error",
    "a tuning parameter is invalid",
    "the process value is not a finite number",
    "the test was aborted by command",
    "the process value did not settle in the gain pretest in time",
    "the process did not respond to the relay step in time (dead time not found)",
    "the relay produced no (or no more) oscillation in time",
    "the measurements give no valid model (a or b not positive)",
    "the relay step does not fit inside the output limits on both sides of u0",
    "the setpoint changed during the test",
    "pv left the safety band around the operating point",
    "the mode was changed during the test (manual override)",
    "the oscillation did not settle within the cycle budget",
    "the oscillation amplitude exceeds the allowed maximum",
    "pv was not refreshed for too many scans (stale input)",
    "the process looks unstable (its response to the relay step grows ever faster)",
    "a load disturbance spoiled the limit cycle and compensating it did not help",
    "the process I/O failed (bus or connection error); the output was restored to u0",
    "the sample time is too coarse to measure the dead time, the lags or the relay period; see "
    "recommended_sample_time",
    "the process is integrating (pv ramps after the relay step, no time constant in sight); "
    "the method needs a self-regulating process",
    "pv drifts more than the block can remove (the linear drift measured in the freeze did "
    "not leave a steady response, or pv left the band with it; a process still settling "
    "from an upset when the test started drifts so too: start it at rest)",
    "the relay cannot swing the actuator in time (its slew across 2 B takes more than half "
    "of the relay's half period, or its backlash is as wide as 2 B)",
)


class _ModelForm(NamedTuple):
    NONE: int = 0
    OVERDAMPED: int = 1
    CRITICAL: int = 2
    UNDERDAMPED: int = 3


ModelForm = _ModelForm()
MODEL_FORM_NAMES = ("none", "overdamped", "critically_damped", "underdamped")


class _Candidate(NamedTuple):
    """The identified models the block compares on the recorded test."""

    CLOSED_FORM: int = 0
    REFINED: int = 1
    CRITICAL: int = 2
    RECORD_FIT: int = 3


Candidate = _Candidate()
CANDIDATE_NAMES = ("closed_form", "refined", "critically_damped", "record_fit")
N_CANDIDATES = len(CANDIDATE_NAMES)


class _WarningBit(NamedTuple):
    """Warning bits (a test that completes may still carry these)."""

    REFINE_NOT_CONVERGED: int = 1
    UNDERDAMPED: int = 2
    NOISE_HIGH: int = 4
    DISTURBANCE_HANDLED: int = 8
    HIGH_ORDER: int = 16
    SAMPLE_TIME_TOO_COARSE: int = 32
    DETUNED: int = 64
    PRETEST_UNSETTLED: int = 128
    RELAY_DELAYED: int = 256


WarningBit = _WarningBit()
WARNING_NAMES = {
    1: "refine_not_converged",
    2: "underdamped",
    4: "noise_high",
    8: "disturbance_handled",
    16: "high_order",
    32: "sample_time_too_coarse",
    64: "detuned",
    128: "pretest_unsettled",
    256: "relay_delayed",
}
WARNING_MESSAGES = {
    1: "the model refinement did not converge: there is no refined model (see model_used)",
    2: "the identified model is underdamped (b^2 < 4a); it is reported in the damped form",
    4: "the pv noise is high for the relay amplitude; see recommended_relay_amplitude",
    8: "a load disturbance biased a limit cycle; the relay was re-centred and the phase repeated",
    16: "the process has lag an SOPDT model does not hold; the closed-form and refined models "
    "take the dead time from the paper's limit-cycle rule (theta_source) and are approximate",
    32: "the sample time is coarse for what the test measured (few scans per dead time, lag or "
    "relay period); see recommended_sample_time",
    64: "the rule's settings gave a sensitivity peak Ms above ms_max on the model or at the "
    "points the relays measured, or crossed over above the relay's frequency w1 (the highest "
    "the test measured), and were detuned until they did not; see pid.detune, pid.ms_model, "
    "pid.ms_measured and pid.band_gain",
    128: "the gain pretest reached its time limit before its tail settled beyond the noise: the "
    "gain comes from the record fit and may be off by more than K_pretest_se; see "
    "recommended_pretest_timeout",
    256: "the relay cycled on the sampling (a lead and no dead time: no -180 deg point of the "
    "process's own) and ran again on its input delayed by a few scans, a delay the model "
    "and the settings allow for; see relay_delay",
}
