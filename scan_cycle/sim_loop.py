"""The fast path: one jitted loop that runs the plant and the function block for N scans.

Per scan k (period h): read y[k] from the plant, add the measurement noise, run the block's
scan step (automatic; start commanded from ``start_scan`` on), write the trace, add the
load disturbance to the output and advance the plant with it. The loop stops ``post_scans``
after the test has ended, or at the end of the trace.
"""

from autotuner.block import scan_step
from autotuner.enums import Mode
from autotuner.jit import jit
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
    noise,
    load_scan,
    load_value,
    sp,
    u_init,
    start_scan,
    post_scans,
    trace_pv,
    trace_cv,
    trace_phase,
):
    """Run until the test has ended plus ``post_scans`` (or the trace is full).

    Returns the number of scans run; the trace arrays hold that many samples."""
    n_noise = noise.shape[0]
    n_max = trace_pv.shape[0]
    stop_at = n_max
    for k in range(n_max):
        y = plant_output(c, d, delay_samples, has_fraction, x, ring, head)
        pv = y + noise[k] if k < n_noise else y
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
        trace_pv[k] = pv
        trace_cv[k] = cv
        trace_phase[k] = state[0].phase
        u = cv + load_value if k >= load_scan else cv
        plant_advance(ad, b_early, b_late, delay_samples, x, ring, head, u)
        if stop_at == n_max and k > start_scan and state[0].busy == 0:
            stop_at = min(n_max, k + 1 + post_scans)
        if k + 1 >= stop_at:
            return k + 1
    return n_max
