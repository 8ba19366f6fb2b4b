"""The block against a process behind a ProcessIO (a CAN bus, an OPC UA server): kernels
compiled before any peer waits, and the real-time session at the scan period.

The lockstep session is ``scan_cycle.experiment.run_experiment(cfg, process=io)``: the
stepped loop as fast as the process answers.
"""

import numpy as np

from scan_cycle.config import Config


def warm_up(cfg: Config) -> None:
    """Compile (or load from the cache) the block's kernels before any peer waits on us."""
    from autotuner.function_block import FunctionBlock

    sp = cfg.plant.gain * cfg.process.operating_point
    FunctionBlock(cfg.tuner, cfg.pid).scan(sp, sp)


def run_realtime(cfg: Config, io, duration_s: float | None = None,
                 start_s: float | None = None):
    """The block at the scan period against ``io`` in real time (monotonic clock, absolute
    deadlines), from now until the test has ended (or duration_s [s], or an I/O fault:
    io_fault); the tune command at start_s [s] (default [scan] start_time). Returns
    (ExperimentResult, Timing); the index I is against the configured plant."""
    from autotuner.function_block import FunctionBlock
    from scan_cycle.experiment import ExperimentResult, model_quality
    from scan_cycle.realtime import run_fixed_period
    from scan_cycle.stepped import step_once
    from scan_cycle.trace import Trace

    h = cfg.scan.sample_time
    u0 = cfg.process.operating_point
    sp = cfg.plant.gain * u0
    fb = FunctionBlock(cfg.tuner, cfg.pid)
    fb.settle(u0, sp)
    if hasattr(io, "block"):
        io.block = fb
    start_scan = int(round((cfg.scan.start_time if start_s is None else start_s) / h))
    n = int(round((cfg.scan.max_duration if duration_s is None else duration_s) / h))
    pv, spt, cv = np.empty(n), np.empty(n), np.empty(n)
    ph = np.empty(n, dtype=np.int8)
    last = {"k": -1, "ok": True}

    def scan(k):
        pv[k], spt[k], cv[k], last["ok"] = step_once(fb, io, k, sp, u0, start_scan)
        ph[k] = fb.phase
        last["k"] = k

    def ended():
        if not last["ok"]:
            return True
        return duration_s is None and last["k"] > start_scan and not fb.busy

    timing = run_fixed_period(scan, h, n, stop=ended)
    k = timing.scans
    trace = Trace.from_arrays(h, spt[:k], pv[:k], cv[:k], ph[:k])
    result = fb.result()
    x = ExperimentResult(cfg, result, trace, model_quality(cfg.plant, result), k * h, k)
    return x, timing
