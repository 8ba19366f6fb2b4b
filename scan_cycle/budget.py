"""Memory of the buffers an experiment's config sizes, known before the run: a config whose
buffers would take more than LIMIT_BYTES is refused with the key to change.

- the dead-time ring: the plant's past inputs over its dead time, at the scan period
  (``plant_sim.model.ring_size`` slots of 8 B);
- the trace at its worst case, a test that runs until ``[scan] max_duration``, with what is
  made from it: 36 B per scan (17 B of pv, cv and phase, and at the peak its growth, the time
  column, the stepped loop's noise and the validation's model replays: 34 B measured);
- the index I's step response of the plant: INDEX_POINTS samples over 10 lag sums, whose
  dead-time ring is at that much finer step;
- a sweep's rows: all are kept for the summary and --json (8 KB each at the peak, measured);
- with figures (``scan_cycle.report.plots``), the trace figure's lines and the closed-loop figure's
  responses over 8 times (lag sum + dead time) at the scan period, with their lines
  (matplotlib keeps some 45 B per point of a line: 140 and 190 B per sample measured).
"""

import math

from plant_sim.model import ring_size, split_delay
from plant_sim.quality import INDEX_POINTS, lag_sum

LIMIT_BYTES = 1 << 30  # 1 GiB
SWEEP_ROW_BYTES = 8192  # a sweep's row in memory at its peak: with the summary and the JSON
TRACE_BYTES_PER_SCAN = 36
FIGURE_BYTES_PER_SCAN = 144  # the trace figure's three lines
CLOSED_LOOP_BYTES_PER_SAMPLE = 200  # four responses, their inputs and their lines
_HUGE = float(1 << 62)  # bytes: more than any machine has, and exact enough as a float


def _ring_bytes(delay: float, step: float) -> float:
    """Bytes of the input ring of a dead time ``delay`` [s] at ``step`` [s]."""
    if delay / step > _HUGE:
        return _HUGE
    return 8.0 * ring_size(split_delay(delay, step)[0])


def buffer_bytes(scan, plant, figures: bool = False) -> list[tuple[str, float, str]]:
    """(buffer, bytes, the config key that sizes it) of a run with ``scan`` (ScanConfig) on
    ``plant`` (PlantSpec); the figures' buffers too with ``figures``."""
    h = scan.sample_time
    scans = min(scan.max_duration / h, _HUGE)
    s = 0.0 if plant.integrating else lag_sum(plant)  # no index I of an integrating plant
    out = [
        ("the dead-time ring", _ring_bytes(plant.delay, h), "[plant] delay"),
        ("the trace", TRACE_BYTES_PER_SCAN * scans, "[scan] max_duration"),
    ]
    if not plant.integrating:
        out.append(("the index I's step response",
                    _ring_bytes(plant.delay, 10.0 * s / (INDEX_POINTS - 1))
                    + 16.0 * INDEX_POINTS, "[plant] delay"))
    if figures:
        samples = min(8.0 * (s + plant.delay) / h, _HUGE)
        out += [
            ("the trace figure", FIGURE_BYTES_PER_SCAN * scans, "[scan] max_duration"),
            ("the closed-loop figure", CLOSED_LOOP_BYTES_PER_SAMPLE * samples, "[plant] delay"),
        ]
    return out


def _gib(n: float) -> str:
    return f"{n / (1 << 30):.3g} GiB" if n < _HUGE else "more than 4e9 GiB"


def over_budget(scan, plant, figures: bool = False) -> str | None:
    """None if the buffers fit in LIMIT_BYTES, else a one-line message naming the largest
    buffer and its key."""
    parts = buffer_bytes(scan, plant, figures)
    total = math.fsum(b for _, b, _ in parts)
    if total <= LIMIT_BYTES:
        return None
    name, size, key = max(parts, key=lambda p: p[1])
    return (f"the run's buffers would take {_gib(total)} ({name} {_gib(size)}), more than "
            f"{_gib(LIMIT_BYTES)}: lower {key}")


def too_many_experiments(n: int) -> str | None:
    """None if a sweep of n experiments keeps its rows in LIMIT_BYTES, else a message."""
    if n * SWEEP_ROW_BYTES <= LIMIT_BYTES:
        return None
    return (f"{n} experiments would keep {_gib(n * SWEEP_ROW_BYTES)} of rows in memory, more "
            f"than {_gib(LIMIT_BYTES)}: at most {LIMIT_BYTES // SWEEP_ROW_BYTES}, lower "
            f"[sweep] seeds")
