"""A sweep's experiments on a Dask distributed cluster (the optional ``cluster`` extra).

    autotune sweep SPEC --scheduler tcp://HOST:8786

The chunks of (index, task) pairs that the local pool would run go to the cluster's workers
as Dask futures; each row is handed on as its chunk finishes (``as_completed``). The variants
are sent to every worker once (``scatter``, broadcast); a worker sets them up the first time a
chunk with them arrives. A worker runs the same ``run_task`` as a local process, so the rows
are the same as the local pool's for the same spec (only ``kernel_s``, a wall time, differs).

Every worker needs this package installed (the same version as the client's) and loads the
numba kernels from the cache in its package directories (autotuner/jit.py): a shared install
written once, or ``python -m scan_cycle.precompile`` run on each worker's install beforehand;
otherwise each worker compiles them on its first chunk.
"""

from scan_cycle.config import ConfigError
from scan_cycle.sweep import engine

CONNECT_TIMEOUT_S = 10.0


def require_dask():
    """The dask.distributed module, or a one-line ConfigError naming the extra."""
    try:
        import dask.distributed
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install 'relay-autotuner[cluster]'") \
            from None
    return dask.distributed


def connect(address: str):
    """A Client of the scheduler at address; ConfigError (one line) if none answers."""
    distributed = require_dask()
    try:
        return distributed.Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {address}: no Dask scheduler answered: {exc}") \
            from None


def worker_count(client) -> int:
    """Threads over all workers of the cluster (at least 1: chunks wait for a worker)."""
    return max(1, sum(client.nthreads().values()))


def _run_chunk(variants, index: bool, chunk: list) -> list[dict]:
    """A chunk's rows on a worker; the variants are set up once per worker."""
    if engine._VARIANTS is not variants:
        engine._init(variants, index, blas_threads=1)
    return [engine.run_task(i, t) for i, t in chunk]


def run_on_cluster(client, spec, chunks: list, finished) -> None:
    """Run the chunks on the cluster; ``finished(row)`` for each row as its chunk finishes.
    Futures still pending on the way out (Ctrl-C) are cancelled."""
    distributed = require_dask()
    [variants] = client.scatter([spec.variants], broadcast=True)
    futures = [client.submit(_run_chunk, variants, spec.index, chunk, pure=False)
               for chunk in chunks]
    try:
        for future in distributed.as_completed(futures):
            for row in future.result():
                finished(row)
    finally:
        client.cancel(futures)
