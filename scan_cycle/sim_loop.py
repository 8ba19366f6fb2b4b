"""The fast path: one jitted loop that runs the plant and the function block for N scans.

Per scan k (period h): read y[k] from the plant, add the measurement noise and the signal
conditions of the measurement (plant_sim.conditions: drift, spikes, quantization), run the
block's scan step (automatic; start commanded from ``start_scan`` on), write the trace, pass
the output through the actuator (slew limit, backlash), add the load disturbance and advance
the plant with it. The loop stops ``post_scans``
after the test has ended, or after ``max_scans``.

A call also returns when the trace arrays are full: called again with longer arrays that
hold the same first scans, it resumes where it stopped (the plant state, the block's records,
the noise and spike generators, the actuator's state and ``loop``, the next scan and the scan
to stop at, carry over), so a trace grows with the scans that run and the result is the one
of a single call.

The noise is drawn scan by scan from a numpy Generator (numba runs numpy's algorithms on the
same bit generator): sample k is the k-th of ``measurement_noise(std, seed, n)``, and only the
scans that run draw one.
"""

from autotuner.block import scan_step
from autotuner.enums import Mode
from autotuner.jit import jit
from plant_sim.conditions import actuated, measured
from plant_sim.kernel import plant_advance, plant_output


@jit
def run_simulation(
    state,
    tuner_params,
    pid_params,
    pid_state,
    ad,
    b_early,
    b_late,
    c,
    d,
    delay_samples,
    has_fraction,
    x,
    ring,
    head,
    rng,
    noise_std,
    signal,
    actuator,
    spike_rng,
    load_scan,
    load_value,
    sp,
    u_init,
    start_scan,
    post_scans,
    max_scans,
    trace_pv,
    trace_cv,
    trace_phase,
    loop,
):
    """Run from scan ``loop[0]`` until the test has ended plus ``post_scans`` (at most
    ``max_scans``), or until the trace arrays (the same length; 0 for no trace) are full.

    ``signal``: the conditions (plant_sim.conditions.signal_tuple); ``actuator`` (float64:
    the slewed output, the backlash position; u_init for a new run) is updated, and so is
    ``loop`` (int64: the next scan, the scan to stop at; [0, max_scans] for a new run).
    Returns the number of scans run so far: the run is over when it equals ``loop[1]``, else
    the trace is full."""
    n_trace = trace_pv.shape[0]
    end = max_scans if n_trace == 0 else min(max_scans, n_trace)
    stop_at = loop[1]
    slewed = actuator[0]
    position = actuator[1]
    for k in range(loop[0], end):
        y = plant_output(c, d, delay_samples, has_fraction, x, ring, head)
        pv = y + rng.normal(0.0, noise_std) if noise_std > 0.0 else y
        pv = measured(signal, pv, k, spike_rng)
        cv = scan_step(
            state,
            tuner_params,
            pid_params,
            pid_state,
            pv,
            sp,
            Mode.AUTO,
            k >= start_scan,
            False,
            u_init,
        )
        if k < n_trace:
            trace_pv[k] = pv
            trace_cv[k] = cv
            trace_phase[k] = state[0].phase
        u, slewed, position = actuated(signal, slewed, position, cv)
        if k >= load_scan:
            u += load_value
        plant_advance(ad, b_early, b_late, delay_samples, x, ring, head, u)
        if stop_at == max_scans and k > start_scan and state[0].busy == 0:
            stop_at = min(max_scans, k + 1 + post_scans)
            loop[1] = stop_at
        if k + 1 >= stop_at:
            loop[0] = k + 1
            actuator[0] = slewed
            actuator[1] = position
            return k + 1
    loop[0] = end
    actuator[0] = slewed
    actuator[1] = position
    return end
