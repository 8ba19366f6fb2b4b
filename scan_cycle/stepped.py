"""The stepped path: a Python loop, one jitted scan per tick, I/O through a ProcessIO.

Same scan order and stop rule as scan_cycle.sim_loop, so both give the same trace for the
same simulated process. This loop does not pace itself: a real-time loop (fixed period,
monotonic clock) wraps the same ``step_once``. A ProcessIO whose I/O fails (a bus error)
raises ProcessFault: the test ends through the block's own abort with io_fault. A ProcessIO
that reads the setpoint too (an OPC UA sp node) sets its ``sp`` attribute with each read:
that scan runs on it instead of the configured one.
"""

import contextlib
import math

import numpy as np

from autotuner.enums import ErrorId, Mode
from autotuner.function_block import FunctionBlock
from scan_cycle.process_io import ProcessIO
from scan_cycle.trace import Trace


class ProcessFault(Exception):
    """The process I/O failed (the bus refused a frame or broke down); the text names it."""


def step_once(
    fb: FunctionBlock, process: ProcessIO, k: int, sp: float, u_init: float, start_scan: int
) -> tuple[float, float, float, bool]:
    """Scan k: read pv (and the process's sp, if it reads one), run the block in automatic
    (start from start_scan on), write cv; returns (pv, sp, cv, True). On a ProcessFault the
    block ends the test with io_fault (u0 back in a running test), that output is written
    once more if the I/O still takes it, and (pv, sp, cv, False) comes back (pv NaN when the
    read failed)."""
    pv = math.nan
    try:
        pv, fresh = process.read()
        if getattr(process, "sp", None) is not None:
            sp = process.sp
        cv = fb.scan(pv, sp, Mode.AUTO, start=k >= start_scan, manual_value=u_init,
                     pv_fresh=fresh)
        process.write(cv)
    except ProcessFault:
        cv = fb.fault(ErrorId.IO_FAULT)
        with contextlib.suppress(ProcessFault):
            process.write(cv)
        return pv, sp, cv, False
    return pv, sp, cv, True


def run_stepped(
    fb: FunctionBlock,
    process: ProcessIO,
    sp: float,
    u_init: float,
    start_scan: int,
    post_scans: int,
    max_scans: int,
) -> Trace:
    """Run until the test has ended plus post_scans (or max_scans), or up to the scan whose
    I/O failed; returns the trace."""
    pv_t = np.empty(max_scans)
    sp_t = np.empty(max_scans)
    cv_t = np.empty(max_scans)
    ph_t = np.empty(max_scans, dtype=np.int8)
    stop_at = max_scans
    n = max_scans
    for k in range(max_scans):
        pv_t[k], sp_t[k], cv_t[k], io_ok = step_once(fb, process, k, sp, u_init, start_scan)
        ph_t[k] = fb.phase
        if stop_at == max_scans and k > start_scan and not fb.busy:
            stop_at = min(max_scans, k + 1 + post_scans)
        if k + 1 >= stop_at or not io_ok:
            n = k + 1
            break
    h = float(fb.tuner_params[0]["sample_time"])
    return Trace.from_arrays(h, sp_t[:n], pv_t[:n], cv_t[:n], ph_t[:n])
