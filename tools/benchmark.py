"""Benchmarks of the scan loop and the CLI, measured in one run on this machine.

    python tools/benchmark.py [--repeat 5] [--cold 3] [--no-sweep] [--markdown [PATH]]

Measures: scans per second of the jitted simulation loop with the whole function block (paper
plant 1 with and without the trace, and plant 4: five lags and a lead, 5 states); the jitted
and the plain-Python loop (the same code with numba's JIT disabled, in a subprocess) timed on
the same work, and their ratio: a whole short experiment (plant 1 at a 0.2 s scan,
configs/plant1_slow_scan.toml: the short profile's phases and the record fit) and the first
20,000 scans of plant 1 at 0.01 s (its whole test when that is shorter); the wall time of one whole
plant-1 experiment after warm-up; `autotune run` wall time with a cold numba cache (each of
``--cold`` runs in a new empty cache, and their median) and a warm one, and its peak memory;
the wall time of `autotune sweep configs/sweep_plant1_noise.toml` (10,000 noisy plant-1
experiments on all cores, warm cache; about a minute, skipped with ``--no-sweep``).

Both modes of the same-work rows run ``_loop_seconds``: a fresh block and plant, the trace
arrays allocated, then only the loop timed (best of the repeats). The two modes give the
same trace and result bit for bit (tests/scan_cycle/test_plain_python_parity.py), so the
ratio compares the same computation.

With the trace, the loop writes 17 bytes per scan into newly allocated memory, and the first
touch of those pages is part of its time (about 0.6 ms of a plant-1 experiment on a 2-core
machine whose page faults are slow); the row without the trace leaves it out.

The loop figures are single-threaded: this process runs with one OpenBLAS thread, because
the worker threads that the setup's small matrix calls (expm in the discretisation) wake
keep spinning for milliseconds and take the second core from the loop (measured on 2 cores:
the same plant-1 loop 6.5 ms with one thread, 10.9 ms with them spinning). `autotune run`
is timed as a user runs it (the BLAS default), and once more with one OpenBLAS thread.
"""

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_USER_BLAS_THREADS = os.environ.get("OPENBLAS_NUM_THREADS")
os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy and scipy load OpenBLAS (see above)

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
REFERENCE_SCANS = 20_000
SHORT_EXPERIMENT = CONFIGS / "plant1_slow_scan.toml"  # plant 1 at h = 0.2 s
SWEEP_SPEC = CONFIGS / "sweep_plant1_noise.toml"
BENCHMARKS_MD = ROOT / "docs" / "benchmarks.md"


def _loop_seconds(config: Path, max_scans: int, repeat: int) -> tuple[int, float]:
    """(scans run, best seconds) of the simulation loop over the first ``max_scans`` scans
    of the experiment of ``config`` (0: the whole experiment), on a fresh block and plant
    each time, trace included; jitted or plain Python as numba is configured. The jitted
    loop is run once first (it compiles or loads the cache)."""
    import numpy as np
    from numba.core import config as numba_config

    from plant_sim.conditions import SG_OFFSET, spike_generator
    from scan_cycle.config import load_config
    from scan_cycle.experiment import _block, _setup, signal_conditions
    from scan_cycle.sim_loop import run_simulation

    cfg = load_config(config)
    setup = _setup(cfg)
    dplant, whole, u_init, sp, start_scan, post_scans, load_scan = setup
    n = min(max_scans, whole) if max_scans > 0 else whole
    best = float("inf")
    scans = 0
    runs = repeat if numba_config.DISABLE_JIT else repeat + 1
    for i in range(runs):
        fb = _block(cfg, u_init, sp)
        signal = signal_conditions(cfg)
        ps = dplant.new_state(u_init - signal[SG_OFFSET])
        pv, cv, ph = np.empty(n), np.empty(n), np.empty(n, dtype=np.int8)
        rng = np.random.default_rng(cfg.process.seed)
        t0 = time.perf_counter()
        scans = run_simulation(
            fb.state, fb.tuner_params, fb.pid_params, fb.pid_state, *dplant.kernel_args(ps),
            rng, cfg.process.noise_std, signal, np.array([u_init, u_init]),
            spike_generator(cfg.process.seed), load_scan, cfg.process.load_step, sp, u_init,
            start_scan, post_scans, n, pv, cv, ph, np.array([0, n]),
        )
        seconds = time.perf_counter() - t0
        if numba_config.DISABLE_JIT or i > 0:
            best = min(best, seconds)
    return scans, best


def _plain_python_seconds(config: Path, max_scans: int, repeat: int) -> tuple[int, float]:
    """``_loop_seconds`` in a subprocess with numba's JIT disabled."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, __file__, "--loop", str(config), str(max_scans),
                          str(repeat)], env=env, cwd=ROOT, capture_output=True, text=True,
                         check=True)
    scans, seconds = out.stdout.split()
    return int(scans), float(seconds)


def _same_work(config: Path, max_scans: int, repeat: int, plain_repeat: int) -> dict:
    """The jitted and the plain-Python loop over the same scans: scans, seconds, ratio."""
    scans, jitted = _loop_seconds(config, max_scans, repeat)
    plain_scans, plain = _plain_python_seconds(config, max_scans, plain_repeat)
    if plain_scans != scans:
        raise RuntimeError(f"{config.name}: plain Python ran {plain_scans} scans, jitted {scans}")
    return {"scans": scans, "jitted": jitted, "plain": plain, "ratio": plain / jitted}


def _experiment_rate(config: Path, repeat: int, trace: bool = True) -> tuple[float, float, int]:
    """(scans per second, seconds per experiment, scans) of the jitted loop, best of repeat;
    with the trace (pv, cv and phase of every scan, as `autotune run` keeps it) or without
    (as a sweep runs)."""
    from scan_cycle.config import load_config
    from scan_cycle.experiment import run_experiment

    cfg = load_config(config)
    run_experiment(cfg, quality=False, trace=trace)  # compile / load the cache
    best = float("inf")
    scans = 0
    for _ in range(repeat):
        x = run_experiment(cfg, quality=False, trace=trace)
        best = min(best, x.wall_time_s)
        scans = x.scans
    return scans / best, best, scans


def _cli_time(cache_dir: str, one_blas_thread: bool = False) -> tuple[float, float]:
    """(wall seconds, peak resident MiB) of `autotune run` with the given numba cache, with
    the user's OpenBLAS threads or one."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    env.pop("OPENBLAS_NUM_THREADS")
    if one_blas_thread:
        env["OPENBLAS_NUM_THREADS"] = "1"
    elif _USER_BLAS_THREADS is not None:
        env["OPENBLAS_NUM_THREADS"] = _USER_BLAS_THREADS
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "scan_cycle.cli", "run"], env=env, cwd=ROOT,
                   capture_output=True, check=True)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    return wall, peak


def _sweep_time(cache_dir: str) -> float:
    """Wall seconds of `autotune sweep SWEEP_SPEC`, as a user runs it, with the given cache."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "scan_cycle.cli", "sweep", str(SWEEP_SPEC),
                    "--no-progress"], env=env, cwd=ROOT, capture_output=True, check=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="experiments timed per loop figure")
    ap.add_argument("--cold", type=int, default=3, help="cold-cache runs of `autotune run`")
    ap.add_argument("--plain-repeat", type=int, default=2,
                    help="plain-Python runs per same-work figure (best of them)")
    ap.add_argument("--no-sweep", action="store_true", help="skip the 10,000-experiment sweep")
    ap.add_argument("--markdown", type=Path, metavar="PATH", nargs="?", const=BENCHMARKS_MD,
                    help="also write the table as Markdown (default path: docs/benchmarks.md)")
    ap.add_argument("--loop", nargs=3, metavar=("CONFIG", "SCANS", "REPEAT"),
                    help=argparse.SUPPRESS)  # one _loop_seconds, for the plain-Python run
    args = ap.parse_args()
    if args.loop:
        scans, seconds = _loop_seconds(Path(args.loop[0]), int(args.loop[1]), int(args.loop[2]))
        print(scans, repr(seconds))
        return
    if args.repeat < 1 or args.cold < 1 or args.plain_repeat < 1:
        ap.error("--repeat, --cold and --plain-repeat must be at least 1")
    load_before = os.getloadavg()[0]
    rate1, t1, n1 = _experiment_rate(CONFIGS / "plant1.toml", args.repeat)
    rate1_bare, t1_bare, _ = _experiment_rate(CONFIGS / "plant1.toml", args.repeat, trace=False)
    rate4, _, n4 = _experiment_rate(CONFIGS / "plant4.toml", args.repeat)
    short = _same_work(SHORT_EXPERIMENT, 0, args.repeat, args.plain_repeat)
    first = _same_work(CONFIGS / "plant1.toml", REFERENCE_SCANS, args.repeat, args.plain_repeat)
    with tempfile.TemporaryDirectory() as root:
        caches = [os.path.join(root, str(i)) for i in range(args.cold)]
        cold_walls = [_cli_time(cache)[0] for cache in caches]
        warm_wall, peak = _cli_time(caches[-1])
        warm_one, _ = _cli_time(caches[-1], one_blas_thread=True)
        sweep = None if args.no_sweep else _sweep_time(caches[-1])
    rows = [
        (f"jitted loop, plant 1 (whole block, {n1} scans)", f"{rate1 / 1e6:.2f} M scans/s"),
        ("same, without the trace", f"{rate1_bare / 1e6:.2f} M scans/s"),
        (f"jitted loop, plant 4 (5 states, {n4} scans)", f"{rate4 / 1e6:.2f} M scans/s"),
    ]
    for label, w in ((f"whole plant-1 experiment at h = 0.2 s ({short['scans']} scans)", short),
                     (f"plant 1 at h = 0.01 s, first {first['scans']} scans", first)):
        rows += [
            (f"{label}: jitted", f"{1e3 * w['jitted']:.2f} ms "
                                 f"({w['scans'] / w['jitted'] / 1e6:.2f} M scans/s)"),
            ("same scans, plain Python", f"{w['plain']:.2f} s "
                                         f"({w['scans'] / w['plain'] / 1e3:.1f} k scans/s)"),
            ("jitted speed / plain-Python speed, same scans", f"{w['ratio']:.0f}"),
        ]
    rows += [
        ("one whole plant-1 experiment after warm-up",
         f"{1e3 * t1:.1f} ms ({1e3 * t1_bare:.1f} ms without the trace)"),
        (f"`autotune run`, cold numba cache (median of {len(cold_walls)})",
         f"{statistics.median(cold_walls):.2f} s ({' / '.join(f'{w:.2f}' for w in cold_walls)})"),
        ("`autotune run`, warm numba cache", f"{warm_wall:.2f} s"),
        ("`autotune run`, warm numba cache, one OpenBLAS thread", f"{warm_one:.2f} s"),
        ("`autotune run`, peak memory", f"{peak:.0f} MiB"),
    ]
    if sweep is not None:
        from scan_cycle.sweep.engine import default_workers

        rows.append((f"`autotune sweep` of 10,000 noisy plant-1 experiments "
                     f"({default_workers()} workers, warm cache)", f"{sweep:.1f} s"))
    table = "\n".join(["| quantity | value |", "|---|---|", *(f"| {q} | {v} |" for q, v in rows)])
    print(table)
    if args.markdown is not None:
        load = (load_before, os.getloadavg()[0])
        args.markdown.write_text(markdown(table, sys.argv[1:], load), encoding="utf-8")
        print(f"wrote {args.markdown}")


def _machine() -> str:
    """CPU model and count, Python and numba versions: what the figures were measured on."""
    import platform

    import numba

    from scan_cycle.sweep.engine import default_workers

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{cpu}, {default_workers()} cores available; Python {platform.python_version()}, "
            f"numba {numba.__version__}, {platform.system()}")


def markdown(table: str, argv: list[str], load: tuple[float, float]) -> str:
    """docs/benchmarks.md: what is measured, the command, the machine and its one-minute load
    average before and after the run (other work on the cores slows every figure), and the
    table."""
    what = __doc__.split("\n\n", 2)[2].strip().replace("``", "`")
    command = " ".join(["python tools/benchmark.py", *argv])
    return (f"# Benchmarks\n\nWritten by `{command}`; run it again to measure on another "
            f"machine.\n\nMeasured on: {_machine()}; one-minute load average {load[0]:.1f} "
            f"before the run, {load[1]:.1f} after it.\n\n{table}\n\n## What is measured\n\n"
            f"{what}\n")

if __name__ == "__main__":
    main()
