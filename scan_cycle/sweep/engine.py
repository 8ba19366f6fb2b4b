"""Batch sweeps: many whole simulated experiments in parallel, one row each, and a summary.

    autotune sweep SPEC [--workers N | --scheduler ADDRESS] [--csv PATH] [--json PATH]
                        [--no-progress]

The spec (scan_cycle.sweep.spec) names the plants, a grid of perturbations, noise levels and
seeds. Each experiment is ``run_experiment(cfg, quality=False)``; the index I of the model used
for tuning is computed here against the true plant's step response, sampled once per plant
and reused (the same numbers as plant_sim.quality.quality_index). Errors of K, theta, T1, T2
are relative to the true SOPDT parameters, where the plant is SOPDT; for other plants they are
empty. An experiment that ends in an error id is a row with that error name.

Workers are processes (``fork`` where the platform has it: the children inherit the kernels
the parent loaded by running the first experiment; else ``spawn``, and they load the numba
cache the parent wrote). Tasks go out in contiguous chunks, plant by plant. With a Dask
scheduler the same chunks run on the cluster's workers (scan_cycle.sweep.cluster).

Ctrl-C: the workers ignore SIGINT; the parent stops, terminates them and returns the rows
that came back (each CSV row is written and flushed as it comes in), so the command prints
the summary of those, writes them to --csv and --json and exits with status 130. The chunks
in the workers' hands at that moment (at most CHUNK experiments each) are lost.
"""

import contextlib
import csv
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from plant_sim.model import PlantError
from plant_sim.quality import plant_reference, sopdt_index
from scan_cycle.atomic import atomic_open, check_distinct_outputs, check_output_path
from scan_cycle.config import ConfigError
from scan_cycle.experiment import run_experiment
from scan_cycle.sweep.spec import SweepSpec, Task, Variant, load_sweep_spec

COLUMNS = (
    "index", "plant", "gain_scale", "tc_scale", "delay_scale", "noise_std", "seed",
    "status", "error", "warnings", "form",
    "K", "theta", "T1", "T2", "a", "b",
    "K_true", "theta_true", "T1_true", "T2_true",
    "K_err", "theta_err", "T1_err", "T2_err", "I",
    "Kp", "Ti", "Td", "scans", "kernel_s",
)
ERROR_KEYS = ("K_err", "theta_err", "T1_err", "T2_err")  # relative: model / true - 1
STAT_KEYS = ERROR_KEYS + ("I",)
CHUNK = 8  # experiments per task sent to a worker, at most
CRASH = "exception:"  # starts the error of a row whose experiment raised (exit status 1)
_CACHE_PLANTS = 4  # true step responses kept per process (1.6 MB each)
NAN = math.nan


# --- one experiment (runs in the workers) ---------------------------------------------------

_VARIANTS: tuple[Variant, ...] = ()
_INDEX = True
_RESPONSES: OrderedDict = OrderedDict()
_RESPONSES_LOCK = threading.Lock()


def _init(variants: tuple[Variant, ...], index: bool, blas_threads: int | None = None) -> None:
    global _VARIANTS, _INDEX
    _VARIANTS, _INDEX = variants, index
    _RESPONSES.clear()
    if blas_threads is not None:
        threadpool_limits(blas_threads, user_api="blas")


def _true_response(i: int) -> tuple[float, float, np.ndarray]:
    """(S, Tend, the true plant's sampled unit-step response) of variant i, cached (one
    cache per process, shared by its threads: a Dask worker may run several)."""
    with _RESPONSES_LOCK:
        hit = _RESPONSES.get(i)
        if hit is None:
            hit = plant_reference(_VARIANTS[i].config.plant)
            _RESPONSES[i] = hit
            if len(_RESPONSES) > _CACHE_PLANTS:
                _RESPONSES.popitem(last=False)
        else:
            _RESPONSES.move_to_end(i)
        return hit


def model_index(i: int, K, theta, a, b) -> float:
    """Index I of K e^{-theta s}/(a s^2 + b s + 1) against variant i's plant: NaN if a
    parameter is missing or the model is not a valid plant (where ``sopdt`` raises).

    plant_sim.quality.sopdt_index against the cached plant response: the number
    quality_index(plant, sopdt(K, theta, a=a, b=b)) gives, except that a model identical to
    the plant gets rounding noise (~1e-11) here instead of quality_index's exact 0."""
    if None in (K, theta, a, b):
        return NAN
    return sopdt_index(_true_response(i), K, theta, a, b)


def _f(v) -> float:
    return NAN if v is None else float(v)


def run_status(result) -> tuple[str, str]:
    """(status, error name) of a sweep row for a TuneResult: done, or error with the error's
    name (simulation_too_short when the test was still running at max_duration)."""
    if result.status == "busy":
        return "error", "simulation_too_short"
    if result.error is not None:
        return "error", result.error["name"]
    return "done", ""


def run_task(index: int, task: Task) -> dict:
    """Run one experiment of the sweep and return its row (never raises for a bad run)."""
    v = _VARIANTS[task.variant]
    cfg = replace(v.config, process=replace(v.config.process, noise_std=task.noise_std,
                                            seed=task.seed))
    row = dict.fromkeys(COLUMNS, NAN)
    row.update(index=index, plant=v.plant, gain_scale=v.gain_scale, tc_scale=v.tc_scale,
               delay_scale=v.delay_scale, noise_std=task.noise_std, seed=task.seed,
               status="error", error="", warnings="", form="", scans=0)
    t = v.sopdt
    if t is not None:
        row.update(K_true=t.K, theta_true=t.theta, T1_true=t.T1, T2_true=t.T2)
    try:
        x = run_experiment(cfg, quality=False, trace=False)
    except PlantError as exc:
        row["error"] = f"plant_invalid: {exc}"
        return row
    except Exception as exc:  # a crash is one bad row, not a lost sweep
        row["error"] = f"{CRASH} {type(exc).__name__}: {exc}"
        return row
    r = x.result
    row.update(scans=x.scans, kernel_s=x.wall_time_s,
               warnings="+".join(w["name"] for w in r.warnings))
    row["status"], row["error"] = run_status(r)
    if row["status"] != "done" or r.model is None:
        return row
    m = r.model
    row.update(form=m.form, K=_f(m.K), theta=_f(m.theta), T1=_f(m.T1), T2=_f(m.T2),
               a=_f(m.a), b=_f(m.b), Kp=_f(r.pid["Kp"]), Ti=_f(r.pid["Ti"]),
               Td=_f(r.pid["Td"]))
    if t is not None:
        for key, true in (("K", t.K), ("theta", t.theta), ("T1", t.T1), ("T2", t.T2)):
            if true != 0.0:
                row[f"{key}_err"] = row[key] / true - 1.0
    if _INDEX:
        row["I"] = model_index(task.variant, m.K, m.theta, m.a, m.b)
    return row


def _run_chunk(chunk: list[tuple[int, Task]]) -> list[dict]:
    return [run_task(i, t) for i, t in chunk]


def _init_worker(variants: tuple[Variant, ...], index: bool, blas_threads: int) -> None:
    """A worker's start: Ctrl-C is for the parent, which terminates the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _init(variants, index, blas_threads)


# --- the sweep --------------------------------------------------------------------------------


class _Bar(tqdm):
    """tqdm without its monitor thread. That thread takes tqdm's lock every 10 s and drops a
    bar's ``miniters`` to 1 (a line per row off a terminal); and a Ctrl-C that lands in the
    main thread while it takes the lock leaves the lock held, so that closing the bar, which
    joins the thread, would wait on it for ever."""

    monitor_interval = 0


def progress_bar(total: int, stream=None, enabled: bool = True) -> tqdm:
    """The sweep's progress bar (tqdm) on stream (default stderr): redrawn in place on a
    terminal (at most 10 times a second), otherwise written at every 10 % done."""
    stream = sys.stderr if stream is None else stream
    tty = hasattr(stream, "isatty") and stream.isatty()
    return _Bar(total=total, file=stream, disable=not enabled or total == 0, desc="sweep",
                unit="run", dynamic_ncols=tty, ncols=None if tty else 80,
                mininterval=0.1 if tty else 0.0, miniters=None if tty else max(1, total // 10))


@dataclass
class SweepResult:
    """The rows in task order (after Ctrl-C those that finished: ``interrupted``, fewer than
    ``planned``) and their summary; wall time [s]."""

    source: str
    rows: list[dict]
    summary: dict
    workers: int
    wall_time_s: float
    planned: int | None = None  # experiments in the spec (None: as many as rows)
    interrupted: bool = False


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _start_method() -> str:
    return "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"


@contextlib.contextmanager
def _sigint_held():
    """SIGINT held back while the workers start (they inherit the mask, then ignore SIGINT);
    one that came meanwhile is delivered to this process after."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _shut_down(pool) -> None:
    """Terminate the workers, with Ctrl-C ignored meanwhile (cut short, it would leave them
    running)."""
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        pool.terminate()
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)


def run_sweep(spec: SweepSpec, workers: int | None = None, progress: bool = True,
              stream=None, start_method: str | None = None, on_row=None,
              scheduler: str | None = None) -> SweepResult:
    """Run every experiment of spec on ``workers`` processes (default: all cores; 1 runs in
    this process), or with ``scheduler`` (an address) on that Dask distributed cluster, and
    return the rows in task order with their summary. ``on_row(row)`` is called with each row
    as it comes in (in any order). Ctrl-C (KeyboardInterrupt) stops the sweep: the result
    then holds the rows that finished, ``interrupted`` set."""
    tasks = spec.tasks()
    client = None
    if scheduler is not None:
        from scan_cycle.sweep.cluster import connect, worker_count

        client = connect(scheduler)
        workers = worker_count(client)
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    bar = progress_bar(len(tasks), stream, progress)
    t0 = time.perf_counter()
    _init(spec.variants, spec.index)
    rows: list[dict | None] = [None] * len(tasks)

    def finished(row: dict) -> None:
        rows[row["index"]] = row
        if on_row is not None:
            on_row(row)
        bar.update(1)

    rest = list(enumerate(tasks))[1:]
    if client is None:
        workers = min(workers, max(len(rest), 1))
    interrupted = False
    try:
        # One BLAS thread: its workers in each experiment's small matrix calls
        # (discretisation, steady state) only spin against the other processes.
        with threadpool_limits(1, user_api="blas"):
            # The first experiment runs here: it loads (or compiles) the kernels before any
            # worker starts, so forked workers inherit them and spawned ones find them cached.
            finished(run_task(0, tasks[0]))
            if client is not None:
                from scan_cycle.sweep.cluster import run_on_cluster

                run_on_cluster(client, spec, _chunks(rest, workers), finished)
            elif workers == 1:
                for i, t in rest:
                    finished(run_task(i, t))
            elif rest:
                _run_pool(spec, _chunks(rest, workers), workers, start_method, finished)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        if client is not None:
            client.close()
    wall = time.perf_counter() - t0
    done = [r for r in rows if r is not None]
    return SweepResult(spec.source, done, summarize(done), workers, wall, len(tasks),
                       interrupted)


def _chunks(rest: list, workers: int) -> list[list]:
    """The (index, task) pairs in contiguous chunks of at most CHUNK, about 8 per worker."""
    size = max(1, min(CHUNK, len(rest) // (8 * workers)))
    return [rest[k : k + size] for k in range(0, len(rest), size)]


def _run_pool(spec: SweepSpec, chunks: list, workers: int, start_method: str | None,
              finished) -> None:
    """The chunks on a pool of ``workers`` processes; ``finished(row)`` for each row as its
    chunk comes back. The pool is terminated on the way out, also on Ctrl-C."""
    ctx = multiprocessing.get_context(start_method or _start_method())
    pool = None
    try:
        with _sigint_held():
            pool = ctx.Pool(workers, initializer=_init_worker,
                            initargs=(spec.variants, spec.index, 1))
        for chunk_rows in pool.imap_unordered(_run_chunk, chunks):
            for row in chunk_rows:
                finished(row)
    finally:
        if pool is not None:
            _shut_down(pool)


# --- summary and outputs ---------------------------------------------------------------------


def _stats(values) -> dict:
    a = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "median": None, "p95": None}
    return {"n": int(a.size), "median": float(np.median(a)), "p95": float(np.percentile(a, 95))}


def _error_name(row: dict) -> str:
    return row["error"].split(":", 1)[0]


def _summary_of(rows: list[dict]) -> dict:
    done = [r for r in rows if r["status"] == "done"]
    stats = {k: _stats(abs(r[k]) for r in done) for k in ERROR_KEYS}
    stats["I"] = _stats(r["I"] for r in done)
    return {
        "experiments": len(rows),
        "done": len(done),
        "errors": dict(sorted(Counter(_error_name(r) for r in rows if r["status"] != "done")
                              .items(), key=lambda kv: (-kv[1], kv[0]))),
        "warnings": dict(sorted(Counter(w for r in rows for w in r["warnings"].split("+") if w)
                                .items(), key=lambda kv: (-kv[1], kv[0]))),
        "stats": stats,
    }


def _group_label(row: dict) -> str:
    scales = [f"{name} x{row[k]:g}" for name, k in
              (("gain", "gain_scale"), ("tc", "tc_scale"), ("delay", "delay_scale"))
              if row[k] != 1.0]
    return " ".join([row["plant"], *scales, f"noise {row['noise_std']:g}"])


def summarize(rows: list[dict]) -> dict:
    """Counts of done runs, errors and warnings by name, and the median and 95th percentile
    of |K, theta, T1, T2 errors| (relative) and of I over the done runs: for all rows and per
    group (plant, grid scales, noise level)."""
    groups: dict[str, list] = {}
    for r in rows:
        groups.setdefault(_group_label(r), []).append(r)
    out = _summary_of(rows)
    out["groups"] = [{"group": g, **_summary_of(rs)} for g, rs in groups.items()]
    return out


def _cell(s: dict, fmt: str, scale: float = 1.0) -> str:
    if s["n"] == 0:
        return "-"
    return f"{scale * s['median']:{fmt}}/{scale * s['p95']:{fmt}}"


def format_summary(res: SweepResult) -> str:
    s = res.summary
    n = s["experiments"]
    count = f"interrupted after {n} of {res.planned}" if res.interrupted else str(n)
    per = f" ({1e3 * res.wall_time_s / n:.2f} ms per experiment)" if n else ""
    lines = [
        f"Sweep {res.source}: {count} experiments on {res.workers} worker(s) in "
        f"{res.wall_time_s:.1f} s{per}",
        f"Done: {s['done']}, errors: {n - s['done']}"
        + ("" if not s["errors"] else " (" + ", ".join(
            f"{k} {v}" for k, v in s["errors"].items()) + ")"),
    ]
    if s["warnings"]:
        lines.append("Warnings: " + ", ".join(f"{k} {v}" for k, v in s["warnings"].items()))
    lines.append("Median/p95 of |relative error| in % (K, theta, T1, T2; SOPDT plants) and of I:")
    head = ("group", "runs", "done", "K %", "theta %", "T1 %", "T2 %", "I")
    table = [head]
    groups = s["groups"] if len(s["groups"]) > 1 else []
    for g in [*groups, {"group": "all", **s}]:
        st = g["stats"]
        table.append((g["group"], str(g["experiments"]), str(g["done"]),
                      *(_cell(st[k], ".2f", 100.0) for k in ERROR_KEYS),
                      _cell(st["I"], ".2g")))
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    for r in table:
        lines.append("  " + "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                      for i, (c, w) in enumerate(zip(r, widths, strict=True))))
    return "\n".join(lines)


def _plain(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _cells(row: dict) -> list:
    return ["" if _plain(row[c]) is None else
            (repr(row[c]) if isinstance(row[c], float) else row[c]) for c in COLUMNS]


def write_csv(rows: list[dict], path: str | Path) -> None:
    """One row per experiment, COLUMNS as the header; missing numbers are empty cells."""
    with csv_rows(path) as out:
        out.finish(rows)


class CsvRows:
    """The rows of a sweep written to an open CSV file as they come in: in task order, each
    as soon as the rows before it are in, flushed."""

    def __init__(self, f):
        self._f, self._w = f, csv.writer(f)
        self._w.writerow(COLUMNS)
        self._next = 0  # index of the next row to write; all before it are written
        self._waiting: dict[int, dict] = {}

    def add(self, row: dict) -> None:
        self._waiting[row["index"]] = row
        while self._next in self._waiting:
            self._w.writerow(_cells(self._waiting.pop(self._next)))
            self._next += 1
        self._f.flush()

    def finish(self, rows: list[dict]) -> None:
        """Write the rows (in task order) not written yet: those after a missing one."""
        for r in rows:
            if r["index"] >= self._next:
                self._w.writerow(_cells(r))
        self._waiting.clear()
        self._f.flush()


@contextlib.contextmanager
def csv_rows(path: str | Path):
    """A CsvRows on a temporary file beside path, renamed over it at the end, also when the
    block raises (a Ctrl-C): every line written is a whole row."""
    with atomic_open(path, "w", keep_partial=True, newline="", encoding="utf-8") as f:
        yield CsvRows(f)


def to_json_dict(res: SweepResult) -> dict:
    return {
        "spec": res.source,
        "workers": res.workers,
        "wall_time_s": res.wall_time_s,
        "planned": len(res.rows) if res.planned is None else res.planned,
        "interrupted": res.interrupted,
        "columns": list(COLUMNS),
        "summary": res.summary,
        "rows": [{c: _plain(r[c]) for c in COLUMNS} for r in res.rows],
    }


def write_json(res: SweepResult, path: str | Path) -> None:
    with atomic_open(path, "w", encoding="utf-8") as f:
        json.dump(to_json_dict(res), f, indent=1)


def sweep_command(args) -> int:
    """``autotune sweep``: run the spec, print the summary, write the tables asked for; 130
    after Ctrl-C (with the rows that finished)."""
    spec = load_sweep_spec(args.spec)
    for option in ("csv", "json"):
        if getattr(args, option) is not None:
            check_output_path(getattr(args, option), option=f"--{option}")
    check_distinct_outputs({"--csv": args.csv, "--json": args.json})
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("give --workers or --scheduler, not both")
    if args.scheduler is not None:
        from scan_cycle.sweep.cluster import require_dask

        require_dask()
    from scan_cycle.precompile import compile_for_cold_start

    with contextlib.ExitStack() as stack:
        out = stack.enter_context(csv_rows(args.csv)) if args.csv else None
        try:
            compile_for_cold_start()
        except KeyboardInterrupt:
            res = SweepResult(spec.source, [], summarize([]), 0, 0.0, spec.count(), True)
        else:
            res = run_sweep(spec, args.workers, progress=not args.no_progress,
                            on_row=None if out is None else out.add, scheduler=args.scheduler)
        if out is not None:
            out.finish(res.rows)
    print(format_summary(res))
    if args.csv:
        print(f"wrote {args.csv}")
    if args.json:
        write_json(res, args.json)
        print(f"wrote {args.json}")
    if res.interrupted:
        return 130
    crashed = sum(str(r["error"]).startswith(CRASH) for r in res.rows)
    if crashed:  # a defect of the autotuner, not a fault of the plant: worth a report
        print(f"autotune: {crashed} experiment(s) crashed (error '{CRASH} ...' in their rows)",
              file=sys.stderr)
        return 1
    return 0
