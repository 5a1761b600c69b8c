"""torch intra-op thread count for a block of work, restored afterwards; a shared pool of helper threads."""

import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

import torch

T = TypeVar("T")

_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


def helper_pool(n: int) -> ThreadPoolExecutor:
    """A process-wide pool of at least ``n`` helper threads, made on first use and kept (starting threads for
    every call would cost more than the few milliseconds of work they are given)."""
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < n:
            if _POOL is not None:
                _POOL.shutdown(wait=False)
            _POOL, _POOL_SIZE = ThreadPoolExecutor(n, thread_name_prefix="cadgrasp-helper"), n
        return _POOL


def share_out(work: Callable[[int, int], T], n: int) -> list[T]:
    """``[work(k, n) for k in range(n)]``, computed at once: ``work(0, n)`` on the calling thread, the others on
    ``helper_pool`` threads (for work that runs outside Python's lock: NumPy, SciPy, torch kernels). ``work(k,
    n)`` is typically the k-th of n interleaved pieces, e.g. ``items[k::n]``."""
    if n <= 1:
        return [work(0, 1)]
    futures = [helper_pool(n - 1).submit(work, k, n) for k in range(1, n)]
    first = work(0, n)
    return [first] + [f.result() for f in futures]


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch threads (None: leave the setting alone)."""
    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
