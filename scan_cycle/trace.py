"""The experiment trace: named arrays, one sample per scan, exportable as CSV or dict."""

import csv
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from autotuner.enums import PHASE_NAMES
from scan_cycle.atomic import atomic_open

COLUMNS = ("t", "sp", "pv", "cv", "phase")


@dataclass(frozen=True)
class Trace:
    """Scan period h [s]; setpoint and pv [pv units], cv [output units], phase
    (autotuner.enums.Phase); t [s] = k h, built when first read."""

    h: float
    sp: np.ndarray
    pv: np.ndarray
    cv: np.ndarray
    phase: np.ndarray

    @cached_property
    def t(self) -> np.ndarray:
        t = np.arange(len(self), dtype=np.float64)
        t *= self.h
        return t

    def __len__(self) -> int:
        return self.pv.shape[0]

    def __iter__(self):
        """Rows as (t, sp, pv, cv, phase) tuples."""
        return zip(*(getattr(self, c) for c in COLUMNS), strict=True)

    def to_csv(self, path: str | Path) -> None:
        """Write the rows with a header to path (whole or not at all: scan_cycle.atomic)."""
        with atomic_open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow([*COLUMNS, "phase_name"])
            for t, sp, pv, cv, ph in self:
                w.writerow(
                    [
                        f"{t:.6f}",
                        repr(float(sp)),
                        repr(float(pv)),
                        repr(float(cv)),
                        int(ph),
                        PHASE_NAMES[int(ph)],
                    ]
                )

    def to_dict(self) -> dict:
        return {c: getattr(self, c).tolist() for c in COLUMNS}

    @classmethod
    def from_arrays(cls, h: float, sp, pv, cv, phase) -> "Trace":
        """Trace of scan period h [s]; sp a constant (a read-only view, no copy) or one sample
        per scan; the arrays are used as they are when they have the right dtype."""
        n = len(pv)
        return cls(
            float(h),
            np.broadcast_to(np.asarray(sp, float), (n,)),
            np.asarray(pv, float),
            np.asarray(cv, float),
            np.asarray(phase, np.int8),
        )
