"""On a cold numba cache, compile the last kernels of the loop in a second process.

A cold start compiles about 30 kernels, most of the time numba's own Python work on one core.
The loop types its callees in order, and the kernels of the last phases (the model fit, the
refinement, the tuning rules) and of the block's end-of-test and outside-a-test scans do not
depend on it: a child process compiles them into the shared on-disk cache while this process
compiles the loop from the first phase on, and the loop then loads them from the cache
(whichever comes second to a kernel loads it). Then the child compiles the quality index's
kernels, which run after the loop. The child starts only when the cache does not hold its
first kernel yet, and it inherits NUMBA_CACHE_DIR. Run as ``python -m scan_cycle.precompile``.
"""

import subprocess
import sys

import numba
from numba import types

from autotuner import block, phases
from autotuner.records import PID_PARAMS, PID_STATE, TUNER_PARAMS, TUNER_STATE

PHASE_KERNELS = (phases.phase_compute, phases.phase_refine, phases.phase_tune)
"""The child's first work, in the order the loop needs it: the last phases, which the loop
reaches after some 8 s of compiling the others (the model fit and the refinement are the
largest). Then the block's end-of-test and outside-a-test scans, which it types last."""


def _records() -> tuple:
    """The record types of the block: state, tuner parameters, PID parameters, PID state."""
    return tuple(numba.from_dtype(d) for d in (TUNER_STATE, TUNER_PARAMS, PID_PARAMS, PID_STATE))


def _phase_signature() -> tuple:
    """(state record, tuner parameter record, pv, t [s], h [s]), as the loop calls them."""
    f8 = types.float64
    return (*_records()[:2], f8, f8, f8)


def _block_kernels() -> tuple:
    """(kernel, signature) of the block's finish and control scans as the simulation loop
    calls them (pv, sp and h float; mode an int; the start edge a bool; pv always fresh)."""
    f8 = types.float64
    rec = _records()
    return (
        (block._finish, (*rec, f8, f8, f8)),
        (block._control_scan, (*rec, f8, f8, types.int64, types.boolean, f8,
                               types.literal(True), f8)),
    )


def kernels() -> list:
    """Every kernel the child compiles, with its signature, in its order."""
    sig = _phase_signature()
    return [(k, sig) for k in PHASE_KERNELS] + list(_block_kernels())


def _cached(kernel, sig) -> bool:
    """Whether the on-disk cache holds kernel for sig (True if that cannot be told)."""
    try:
        return kernel._cache.load_overload(sig, kernel.targetctx) is not None
    except AttributeError:  # a numba without this cache interface: do not start the child
        return True


_children: list[subprocess.Popen] = []  # kept until exit: a child may outlive the command


def start_background_compile() -> subprocess.Popen | None:
    """Start the child that compiles kernels() when the cache is cold; None when warm."""
    if _cached(PHASE_KERNELS[0], _phase_signature()):
        return None
    child = subprocess.Popen(
        [sys.executable, "-m", "scan_cycle.precompile"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    _children.append(child)
    return child


def main() -> None:
    for kernel, sig in kernels():
        kernel.compile(sig)
    # then the quality index's kernels (the plant's and the SOPDT model's responses), which the
    # loop does not use: compiled by one small index (scipy is imported only now)
    from plant_sim.model import PlantSpec
    from plant_sim.quality import plant_reference, sopdt_index

    plant = PlantSpec((1.0,), (1.0, 2.0, 1.0), 0.5)  # 2 states, as the default plant 1
    sopdt_index(plant_reference(plant, 11), 1.0, 0.5, 1.0, 2.0)


if __name__ == "__main__":
    main()
