"""Thread pools for the per-frame loops of ``map`` and ``relocalize``.

The cores belong to KISS-ICP (TBB) and Open3D (OpenMP). NumPy's OpenBLAS and torch would each start a pool
of their own for the small per-scan products (3x3 times 120k points, one network input); after each call
their threads spin-wait, taking the cores from the others. On the 2-core machine KISS-ICP odometry ran at
62-67 ms per frame with a multi-threaded OpenBLAS and 57-59 ms with one thread (simulated HDL-64 scans).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from threadpoolctl import threadpool_limits


@contextmanager
def frame_loop_threads() -> Iterator[None]:
    """One BLAS thread and one torch thread inside, the previous settings restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(threads)
