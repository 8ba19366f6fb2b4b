"""Structured numpy dtypes for the block's parameters and state.

Kernels take one-element record arrays (``rec[0]`` is a view, writes go back to the array).
Times are in seconds, frequencies in rad/s, gains in output units per pv unit.
"""

import numpy as np

from .conditioning import ACTUATOR_SLOTS, DRIFT_SLOTS, LSB_SLOTS, OUTLIER_SLOTS
from .detectors import CYCLE_SLOTS, DELAY_MAX, LC_SLOTS, MA_MAX, MA_SLOTS, STEADY_SLOTS
from .enums import N_CANDIDATES, N_PHASES
from .oe_fit import FIT_SLOTS, OE_BLOCKS, OE_INFO_SLOTS, STEP_BLOCKS
from .step_fit import REC_SLOTS

RECORD_BLOCKS = 4096

PID_PARAMS = np.dtype(
    [
        ("kp", "f8"),  # proportional gain (ideal/ISA form)
        ("ti", "f8"),  # integral time [s]; 0 disables the integral
        ("td", "f8"),  # derivative time [s]
        ("deriv_filter", "f8"),  # N: derivative filter time constant is Td/N
        ("tt", "f8"),  # anti-windup tracking time [s]; 0 = sqrt(Ti*Td) or Ti
        ("out_min", "f8"),
        ("out_max", "f8"),
    ]
)

PID_STATE = np.dtype(
    [
        ("integral", "f8"),  # integral term in output units
        ("dterm", "f8"),  # filtered derivative term in output units
        ("pv_prev", "f8"),
        ("initialized", "i8"),
        ("limited", "i8"),  # 1 while the output sits on a limit
    ]
)

TUNER_PARAMS = np.dtype(
    [
        ("sample_time", "f8"),  # scan period h [s]
        ("relay_amplitude", "f8"),  # B, output units
        ("relay_hysteresis", "f8"),  # relay hysteresis in the limit cycles, pv units
        ("freeze_time", "f8"),  # time the output is held before the pretest [s]
        ("steady_window", "f8"),  # steady-state detector window [s]
        ("steady_tol", "f8"),  # remaining change / step size that counts as steady
        ("pretest_timeout", "f8"),  # [s]
        ("dead_time_threshold", "f8"),  # response threshold as a fraction of |K*B|
        ("dead_time_timeout", "f8"),  # [s]
        ("sat_slope_factor", "f8"),  # saturation relay slope / Ku (1.15)
        ("min_cycles", "i8"),  # cycles before the convergence check
        ("max_cycles", "i8"),  # cycles before the phase gives up
        ("period_tol", "f8"),  # relative change of successive periods that counts as converged
        ("amplitude_tol", "f8"),  # same for amplitudes
        ("cycle_timeout_factor", "f8"),  # a cycle phase may last this many pretest durations
        ("mismatch_tol", "f8"),  # relay-cycle mismatch process/model that means high order
        ("refine", "i8"),  # 1: refine the closed-form model by simulation
        ("refine_max_iter", "i8"),
        ("refine_tol", "f8"),  # relative period mismatch that ends the refinement
        ("tune_from_refined", "i8"),  # 1: tune from the refined model when it converged
        ("rule", "i8"),  # tuning rule (autotuner.tuning.RULE_*)
        ("tau_c", "f8"),  # SIMC closed-loop time constant [s]; 0 = theta
        ("pv_band", "f8"),  # |pv - y0| that aborts the test [pv units]; 0 = 4 |K B|
        ("max_amplitude", "f8"),  # largest cycle amplitude [pv units]; 0 = 2 |K B|
        ("setpoint_tol", "f8"),  # setpoint change that aborts the test [pv units]
        ("stale_scans", "i8"),  # scans without a fresh pv that abort the test
        ("max_disturbance_retries", "i8"),  # re-centred repeats of a disturbed cycle phase
        ("noise_ratio_max", "f8"),  # noise / |K B| above which noise_high is warned
        ("record_fit", "i8"),  # 1: fit the model to the whole record, tune from the best fit
        ("fit_max_iter", "i8"),  # Levenberg-Marquardt steps of each record fit
        ("profile", "i8"),  # test sequence (autotuner.enums.Profile)
        ("actuator_rate", "f8"),  # the actuator's slew limit [cv/s]; 0 = none
        ("actuator_backlash", "f8"),  # its backlash, total width [cv]; 0 = none
        ("ms_max", "f8"),  # largest sensitivity peak Ms of the new PID on the model (> 1)
    ]
)

TUNER_STATE = np.dtype(
    [
        # lifecycle
        ("initialized", "i8"),
        ("mode", "i8"),
        ("mode_before", "i8"),
        ("mode_request_at_start", "i8"),
        ("prev_start", "i8"),
        ("prev_abort", "i8"),
        ("phase", "i8"),
        ("phase_scans", "i8"),
        ("tune_scans", "i8"),
        ("busy", "i8"),
        ("done", "i8"),
        ("error", "i8"),
        ("error_id", "i8"),
        ("warnings", "i8"),
        ("cv", "f8"),
        ("phase_start", "f8", (N_PHASES,)),
        ("phase_end", "f8", (N_PHASES,)),
        # operating point and saved settings
        ("u0", "f8"),
        ("sp0", "f8"),  # setpoint at the start of the test
        ("u_bias", "f8"),  # relay centre shift that compensates a load step [cv]
        ("relay_sum", "f8"),  # sum and count of the relay output over the running cycle
        ("relay_count", "f8"),
        ("cycle_bias", "f8"),  # mean relay output over the last cycle [cv]
        ("cycle_bias_prev", "f8"),  # the same over the cycle before [cv]
        ("stale_count", "i8"),
        ("pv_good", "f8"),  # last fresh pv of the test [pv units]
        ("pv_slope", "f8"),  # its change per scan over the last fresh pair [pv units]
        ("bridge_scans", "i8"),  # held scans right before this fresh one
        ("bridge_error", "f8"),  # this fresh pv less their extrapolation [pv units]
        ("disturbance_retries", "i8"),
        ("recommended_amplitude", "f8"),  # relay amplitude for noise_ratio_max [cv]
        ("y0", "f8"),
        ("y_sum", "f8"),
        ("dy2_sum", "f8"),  # sum of squared pv differences in the freeze window
        ("y_last", "f8"),
        ("noise_std", "f8"),  # pv noise estimated in the freeze window [pv units]
        ("hysteresis", "f8"),  # relay hysteresis in use [pv units]
        ("filter_scans", "i8"),  # moving-average length for noisy signals
        ("filter_delay", "f8"),  # the first loop's delay besides the process's [s]: the
        # moving average's (filter_scans - 1) h / 2 and relay_delay h
        ("ma", "f8", (MA_SLOTS,)),
        ("ma_ring", "f8", (MA_MAX,)),
        ("relay_delay", "i8"),  # scans relay1's input is delayed by (0: none)
        ("relay2_delay", "i8"),  # ... relay2's
        ("second_delay", "f8"),  # the second loop's delay besides the process's [s]
        ("delay_ring", "f8", (DELAY_MAX,)),
        ("old_kp", "f8"),
        ("old_ti", "f8"),
        ("old_td", "f8"),
        ("step_sign", "f8"),  # +1/-1: direction of the pretest relay step
        ("plant_sign", "f8"),  # sign of K once known
        # detectors
        ("steady", "f8", (STEADY_SLOTS,)),
        ("cycle", "f8", (CYCLE_SLOTS,)),
        ("response_scans", "i8"),  # scans from the pretest step to the first response
        ("pretest_duration", "f8"),
        ("pretest_predicted", "i8"),  # 1: ended on its extrapolated final value; 2: noisy,
        # its tail not settled (phases.PRETEST_UNSETTLED)
        ("record", "f8", (RECORD_BLOCKS,)),  # pv of the pretest (autotuner.step_fit)
        ("record_info", "f8", (REC_SLOTS,)),
        ("record_scans", "i8"),  # scans recorded
        ("step_scan", "i8"),  # record scan of the rising relay step
        ("edge_scan", "i8"),  # record scan of the falling relay edge
        ("record_theta", "f8"),  # dead time of the last record fit [s] (NaN: none)
        ("record_w1", "f8"),  # the frequencies that fit used [rad/s]
        ("record_w2", "f8"),
        ("theta_move", "f8"),  # last dead-time step of the refinement [s] (inf: none)
        ("theta_tol", "f8"),  # dead-time step that ends its alternation [s]
        ("hold_scans", "i8"),  # the dead-time phase holds u0 until this scan
        ("edge_y", "f8"),  # pv at the falling relay edge
        ("edge_final", "f8"),  # value pv was still settling towards at the edge
        ("edge_rate", "f8"),  # decay rate of that settling [1/s]
        ("step_area", "f8"),  # sum of pv - y0 over the pretest's scans [pv units]
        ("step_tar", "f8"),  # the pretest step's average residence time [s]
        ("relay_out", "f8"),  # last relay contribution to the output
        ("integrator", "f8"),  # integral of the error in the second experiment [pv*s]
        ("ripple_band", "f8"),  # hysteresis until the second experiment's first switch [pv*s]
        ("second_skipped", "i8"),  # 1: the short profile skipped the second experiment
        ("bias_recounts", "i8"),  # relay2 cycles counted anew after a biased count
        ("slope", "f8"),  # saturation relay slope of the phase
        ("lc", "f8", (LC_SLOTS,)),
        # measurements
        ("K", "f8"),  # static gain in use (the pretest's; the pretest fit's after a noisy
        # pretest that timed out unsettled)
        ("K_pretest", "f8"),
        ("K_pretest_se", "f8"),  # its standard error from the noise (0 noise-free)
        ("dead_time", "f8"),
        ("limit_cycle_delay", "f8"),
        ("amplitude1", "f8"),
        ("Ku1", "f8"),
        ("period1_relay", "f8"),
        ("period1", "f8"),
        ("omega1", "f8"),
        ("amplitude2", "f8"),
        ("Ku2", "f8"),
        ("period2_relay", "f8"),
        ("period2", "f8"),
        ("omega2", "f8"),
        ("slope1", "f8"),
        ("slope2", "f8"),
        # closed-form model
        ("theta", "f8"),
        ("theta_source", "i8"),
        ("theta_c", "f8"),
        ("Tm", "f8"),
        ("a", "f8"),
        ("b", "f8"),
        ("T1", "f8"),
        ("T2", "f8"),
        ("form", "i8"),
        # refined model
        ("refined", "i8"),
        ("refine_iter", "i8"),
        ("high_order", "i8"),  # 1: the limit-cycle delay showed unmodelled lag
        ("amplitude1_model", "f8"),  # the first model's relay-cycle amplitude
        ("amplitude_slope", "f8"),  # its change with the dead time [pv/s] (NaN: not yet)
        ("rtheta", "f8"),
        ("omega1_eff", "f8"),
        ("omega2_eff", "f8"),
        ("ra", "f8"),
        ("rb", "f8"),
        ("rT1", "f8"),
        ("rT2", "f8"),
        ("rform", "i8"),
        # new controller
        ("new_kp", "f8"),
        ("new_ti", "f8"),
        ("new_td", "f8"),
        ("deriv_filter", "f8"),  # the PID's derivative filter N, copied at the test start
        ("ms_model", "f8"),  # Ms of the new PID on the model tuned from
        ("band_gain", "f8"),  # its largest loop gain above w1 (autotuner.sensitivity.band_gain)
        ("ms_measured", "f8"),  # its largest |S| at the points the relays measured
        # (autotuner.sensitivity.measured_ms)
        ("alternative", "f8", (3,)),  # (theta, a, b) of the alternative model the settings
        # were also held on (autotuner.sensitivity.robust_tune), NaN without one
        ("detune", "f8"),  # factor the rule's settings were detuned by (1: none)
        # detector memories of the refinement's simulated loop (autotuner.refine.model_cycle)
        ("model_cycle", "f8", (CYCLE_SLOTS,)),
        ("model_ma", "f8", (MA_SLOTS,)),
        ("model_ma_ring", "f8", (MA_MAX,)),
        ("model_delay_ring", "f8", (DELAY_MAX,)),
        # the whole test recorded, and the model fitted to it (autotuner.oe_fit)
        ("oe_u", "f8", (OE_BLOCKS,)),  # output relative to u0, block means [cv]
        ("oe_y", "f8", (OE_BLOCKS,)),  # pv, block means
        ("oe_info", "f8", (OE_INFO_SLOTS,)),
        ("oe_fit", "f8", (FIT_SLOTS,)),
        ("fK", "f8"),  # the fitted model
        ("ftheta", "f8"),
        ("fa", "f8"),
        ("fb", "f8"),
        ("fform", "i8"),
        ("fitted", "i8"),  # 1: the record fit gave a model
        ("fit_stage", "i8"),  # the record fit's stage (phases.STAGE_HELD and on)
        ("gain_fit_kept", "f8", (FIT_SLOTS,)),  # the best gain model fitted before this one
        ("fit_sse_free", "f8"),  # the record fit's residual with its gain free [pv^2]
        ("K_gain_model", "f8"),  # the gain model's gain (NaN: not fitted)
        ("gain_model_gain", "f8"),  # the gain the gain model's fit holds (NaN: fitted)
        ("gain_from_model", "i8"),  # 1: the record fit's model has the gain model's gain
        ("lsb_gain_held", "i8"),  # 1: a quantized record's free gain left the pretest's LSB band
        # the gain model's step response and its SOPDT approximation (autotuner.oe_fit)
        ("step_u", "f8", (STEP_BLOCKS,)),
        ("step_y", "f8", (2 * STEP_BLOCKS,)),  # and behind it the index-norm fit's weights
        ("step_info", "f8", (OE_INFO_SLOTS,)),
        ("step_fit", "f8", (FIT_SLOTS,)),
        ("step_dt", "f8"),  # its block length [s]
        ("step_approx", "i8"),  # 1: the record fit's model is that approximation
        ("step_norm", "f8"),  # its sum of |error| on the step (the index's norm)
        ("step_gain", "f8"),  # its gain, a share of the gain model's (1 unless refitted in it)
        ("step_rounds", "i8"),  # rounds of its reweighted fit in that norm
        ("floored", "f8", (3,)),  # noise-free: (theta, a, b) of that approximation with the
        # measured dead time as its floor, when the one without a floor answers sooner
        ("fit_sse_held", "f8"),  # that fit's residual over the freeze and pretest [pv^2]
        ("cand_fit", "f8", (N_CANDIDATES,)),  # each candidate's fit on the record [%]
        ("model_used", "i8"),  # the candidate tuned from (autotuner.enums.Candidate)
        ("slope_steps", "i8"),  # raises of the saturation relay's slope in the phase
        ("max_excursion", "f8"),  # largest |pv - y0| since the pretest step [pv units]
        ("pretest_excursion", "f8"),  # the same over the gain pretest [pv units]
        # measurement conditioning (autotuner.conditioning)
        ("outlier", "f8", (OUTLIER_SLOTS,)),
        ("drift", "f8", (DRIFT_SLOTS,)),
        ("lsb", "f8", (LSB_SLOTS,)),
        ("actuator", "f8", (ACTUATOR_SLOTS,)),
        # diagnosis
        ("recommended_pretest_timeout", "f8"),  # pretest_timeout for a settled tail [s] (NaN:
        # settled, or a limit of its own ended it: docs/method.md 2.2)
        ("recommended_sample_time", "f8"),  # largest h the measurements support [s] (NaN: ok)
    ]
)


def new_record(dtype: np.dtype) -> np.ndarray:
    """A one-element record array of ``dtype``, zero-filled (the first-scan state).

    A recarray view, so ``rec[0].field`` also works with numba's JIT disabled."""
    return np.zeros(1, dtype=dtype).view(np.recarray)
