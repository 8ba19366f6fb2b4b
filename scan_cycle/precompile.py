"""On a cold numba cache, compile the loop's kernels in two processes.

A cold start compiles about 35 kernels, most of the time numba's own Python work. The phases
and the block's scans are kernels of their own, which the loop only calls: compiled before it,
in any process, the loop finds them in memory or in the on-disk cache. So on a cold cache this
process starts a child that compiles the record fit's, the refinement's and the dead-time
timer's phases, the first scan and the fault checks (about half the work), compiles the
block's other scans and the other phases itself, and waits until the child's are in the
cache; the loop's own compile then loads them and compiles nothing twice. After those kernels
the child compiles the quality index's, which run after the loop. The child starts only when
the cache does not hold its first kernel yet, and it inherits NUMBA_CACHE_DIR. Run as
``python -m scan_cycle.precompile``.

``precompile`` (``autotune precompile [CONFIG]``, and the set-up step of ``make``) does all
of it ahead of a first run: the two processes, then the loop and the index I's kernels for
the config's plant, so ``autotune run`` finds every kernel in the cache.
"""

import os
import subprocess
import sys
import time

import numba
from numba import types

from autotuner import block, phases
from autotuner.records import PID_PARAMS, PID_STATE, TUNER_PARAMS, TUNER_STATE

CHILD_PHASES = (phases.phase_compute, phases.phase_refine, phases.phase_fit,
                phases.phase_dead_time)
"""The child's phases: the closed form with the fit of the recorded pretest, the refinement
with its model loops, then the dead-time timer, which shares no compiled callee with this
process's kernels. With the first scan and the fault checks after them, the two processes
take about as long (7.3 s and 7.4 s in one cold start)."""

PARENT_PHASES = (
    phases.phase_freeze, phases.phase_gain_pretest,
    phases.phase_relay1, phases.phase_sat_relay1, phases.phase_relay2, phases.phase_sat_relay2,
    phases.phase_tune,
)
"""The other phases, compiled by this process while the child compiles its own."""

WAIT_LIMIT_S = 300.0  # the longest wait for the child; then the loop compiles what is missing
_POLL_S = 0.02


def _records() -> tuple:
    """The record types of the block: state, tuner parameters, PID parameters, PID state."""
    return tuple(numba.from_dtype(d) for d in (TUNER_STATE, TUNER_PARAMS, PID_PARAMS, PID_STATE))


def _phase_signature() -> tuple:
    """(state record, tuner parameter record, pv, t [s], h [s]), as the loop calls them."""
    f8 = types.float64
    return (*_records()[:2], f8, f8, f8)


def _block_kernels() -> tuple:
    """(kernel, signature) of the block's scans outside the phases, as the simulation loop
    calls them (pv, sp, h and the manual value float; mode, phase and error id ints; the
    start edge a bool; never an abort, pv always fresh)."""
    f8, i8 = types.float64, types.int64
    st, tp, pp, ps = _records()
    return (
        (block._control_scan, (st, tp, pp, ps, f8, f8, i8, types.boolean, f8,
                               types.literal(True), f8)),
        (block._abort, (st, pp, ps, f8, f8, f8, i8)),
        (block._finish, (st, tp, pp, ps, f8, f8, f8)),
        (block._after_phase, (st, tp, pp, ps, f8, f8, f8, i8, i8)),
    )


def _child_block_kernels() -> tuple:
    """(kernel, signature) of the block's scans that call no kernel of the others: the first
    scan and the fault checks, compiled by the child after its phases."""
    f8, i8 = types.float64, types.int64
    st, tp, pp, ps = _records()
    return (
        (block._first_scan, (st, pp, ps, f8, f8, i8, f8, f8)),
        (block._supervise, (st, tp, f8, f8, i8, types.literal(False), types.literal(True))),
    )


def child_kernels() -> list:
    """(kernel, signature) of the loop's kernels the child compiles, in its order."""
    sig = _phase_signature()
    return [(k, sig) for k in CHILD_PHASES] + list(_child_block_kernels())


def parent_kernels() -> list:
    """(kernel, signature) of the loop's kernels this process compiles before the loop."""
    sig = _phase_signature()
    return list(_block_kernels()) + [(k, sig) for k in PARENT_PHASES]


def _cached(kernel, sig) -> bool:
    """Whether the on-disk cache holds kernel for sig: its index names a data file for sig and
    the file is there (numba writes the index first, each file whole). Read without loading
    the kernel, which the loop loads if it needs it; True if that cannot be told."""
    try:
        cache = kernel._cache
        files = cache._cache_file
        name = files._load_index().get(cache._index_key(sig, kernel.targetctx.codegen()))
    except AttributeError:  # a numba without this cache interface: do not start the child
        return True
    return name is not None and os.path.exists(os.path.join(files._cache_path, name))


_children: list[subprocess.Popen] = []  # kept until exit: a child may outlive the command


def start_background_compile() -> subprocess.Popen | None:
    """Start the child that compiles child_kernels() (then the index's) when the cache is
    cold; None when warm."""
    kernel, sig = child_kernels()[0]
    if _cached(kernel, sig):
        return None
    child = subprocess.Popen(
        [sys.executable, "-m", "scan_cycle.precompile"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    _children.append(child)
    return child


def wait_for_child(child: subprocess.Popen, limit_s: float = WAIT_LIMIT_S) -> bool:
    """Wait until the child's last loop kernel is in the cache (true), or the child ended
    without it or limit_s passed (false: the loop compiles what is missing itself)."""
    kernel, sig = child_kernels()[-1]
    deadline = time.monotonic() + limit_s
    while not _cached(kernel, sig):
        if child.poll() is not None or time.monotonic() > deadline:
            return _cached(kernel, sig)
        time.sleep(_POLL_S)
    return True


def compile_for_cold_start() -> subprocess.Popen | None:
    """On a cold cache, have every kernel the loop calls compiled before the loop compiles:
    the record fit's and the refinement's phases by the child, the others and the block's
    scans here. Nothing to do on a warm cache. Returns the child, which goes on with the
    index's kernels (None when warm)."""
    child = start_background_compile()
    if child is None:
        return None
    for kernel, sig in parent_kernels():
        kernel.compile(sig)
    wait_for_child(child)
    return child


def precompile(cfg) -> float:
    """Compile into the on-disk cache (or find there) every kernel ``autotune run`` calls for
    the plant of cfg (a scan_cycle.config.Config): the phases and the block's scans (in two
    processes on a cold cache), the loop, then the index I's. Returns the time taken [s]."""
    from plant_sim.quality import plant_reference, sopdt_index
    from scan_cycle.experiment import compile_loop

    t0 = time.perf_counter()
    child = compile_for_cold_start()
    compile_loop(cfg)
    if child is not None:  # its index kernels: then found in the cache, not compiled twice
        try:
            child.wait(WAIT_LIMIT_S)
        except subprocess.TimeoutExpired:
            pass
    sopdt_index(plant_reference(cfg.plant), 1.0, 0.5, 1.0, 2.0)  # a model of this plant
    return time.perf_counter() - t0


def cache_dir() -> str | None:
    """The folder of the loop's on-disk cache (None if this numba does not tell)."""
    from scan_cycle.sim_loop import run_simulation

    return getattr(getattr(run_simulation, "_cache", None), "_cache_path", None)


def main() -> None:
    for kernel, sig in child_kernels():
        kernel.compile(sig)
    # then the quality index's kernels (the plant's and the SOPDT model's responses), which the
    # loop does not use: compiled by one small index (scipy is imported only now)
    from plant_sim.model import PlantSpec
    from plant_sim.quality import plant_reference, sopdt_index

    plant = PlantSpec((1.0,), (1.0, 2.0, 1.0), 0.5)  # 2 states, as the default plant 1
    sopdt_index(plant_reference(plant, 11), 1.0, 0.5, 1.0, 2.0)


if __name__ == "__main__":
    main()
