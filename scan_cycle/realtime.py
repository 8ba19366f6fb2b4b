"""Fixed-period scan loop: a monotonic clock, absolute deadlines, overrun counting, jitter.

Scan k is due at t0 + k*period (absolute, so lateness never accumulates into drift). A scan
that ends after the next deadline is an overrun: it is counted and the loop resynchronises
to the next deadline still ahead instead of bursting to catch up. Lateness is how late each
scan started after its deadline.
"""

import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Timing:
    """Scan start lateness [s] and overruns of a fixed-period run; ``skipped`` counts the
    deadlines that passed with no scan (an overrun resynchronises past them)."""

    period: float
    scans: int
    overruns: int
    lateness_p50: float
    lateness_p99: float
    lateness_max: float
    skipped: int = 0

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def run_fixed_period(step, period: float, n_scans: int, clock=time.monotonic,
                     sleep=time.sleep, stop=lambda: False) -> Timing:
    """Call ``step(k)`` at each deadline until n_scans or ``stop()``; returns the timing."""
    lateness = np.empty(n_scans)
    overruns = 0
    t0 = clock()
    k = 0
    slot = 0  # deadline index
    while k < n_scans and not stop():
        deadline = t0 + slot * period
        now = clock()
        if now < deadline:
            sleep(deadline - now)
            now = clock()
        lateness[k] = now - deadline
        step(k)
        k += 1
        end = clock()
        slot += 1
        if end > t0 + slot * period:  # finished after the next deadline: overrun
            overruns += 1
            slot = int((end - t0) // period) + 1
    late = lateness[:k] if k else np.zeros(1)
    return Timing(period, k, overruns, float(np.percentile(late, 50)),
                  float(np.percentile(late, 99)), float(late.max()), slot - k)
