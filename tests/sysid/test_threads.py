"""Fits side by side: order kept, and BLAS held to one thread where identify asks for it."""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import threadpool_info

from worm_pipe.sysid.threads import one_blas_thread, parallel_map


def test_parallel_map_keeps_the_order_of_its_items():
    """The later items finish first (they sleep less); the results still come in the items' order."""
    items = [0.05, 0.03, 0.01, 0.0]

    def slow(x):
        time.sleep(x)
        return x * 10

    assert parallel_map(slow, items, 2) == parallel_map(slow, items, 1) == [x * 10 for x in items]
    assert parallel_map(slow, [], 2) == []


def _blas_threads() -> list[int]:
    np.linalg.svd(np.ones((4, 3)))  # OpenBLAS loaded
    return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]


def test_one_blas_thread_holds_blas_to_one_thread_and_restores_it():
    before = _blas_threads()
    assert before, "no BLAS library found by threadpoolctl"
    with one_blas_thread():
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before
