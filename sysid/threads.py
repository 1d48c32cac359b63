"""Independent fits run side by side in threads: JAX and the linear algebra release the GIL, so two
threads keep the two cores of the speed target busy (`worm_pipe.sysid.identify.CANDIDATE_WORKERS`).

The fits' own linear algebra (the trust region's SVD of a Jacobian of some 10^4 rows x 6-20
columns) is small, and OpenBLAS's worker threads busy-wait after each call, on the core the other
fit's JAX evaluation needs. :func:`one_blas_thread` holds OpenBLAS to the calling thread. Measured on
the 6 x 6000 tether twin (2 cores): one base-model fit of 40 evaluations 5.5 s wall / 9.9 s CPU
with OpenBLAS's default threads, 4.3 s / 4.4 s with one; two fits side by side 5.7 s -> 3.7 s.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

_UNWINDING = threading.Event()  # set while a parallel_map unwinds (Ctrl-C, or an error in one of its items)


def unwinding() -> bool:
    """Whether the fits in worker threads should stop: checked by each model evaluation
    (`worm_pipe.sysid.fit.Objective`), so that a worker ends within one evaluation."""
    return _UNWINDING.is_set()


def parallel_map(fn: Callable[[T], R], items: Iterable[T], workers: int) -> list[R]:
    """``[fn(x) for x in items]``, ``workers`` at a time; the results keep the order of ``items`` and,
    for functions that depend only on their argument, do not depend on ``workers``.

    On Ctrl-C (or an error in one item) the fits still running stop at their next model evaluation
    (:func:`unwinding`) instead of running to their end: the pool's exit waits for its threads, and on
    the 6 x 6000 clean no-effect twin a Ctrl-C among the candidates took 8.5-13 s to exit.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    outermost = threading.current_thread() is threading.main_thread()  # a map inside an item just raises
    pool = ThreadPoolExecutor(max_workers=min(workers, len(items)))
    try:
        return list(pool.map(fn, items))
    except BaseException:
        if outermost:
            _UNWINDING.set()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if outermost:  # every pool below it is down by now
            _UNWINDING.clear()


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS/LAPACK (numpy's and scipy's OpenBLAS) on one thread inside the block, restored after it."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
