"""How many threads a run computes with: torch's intra-op pool and the BLAS library under numpy's matrix products.

Both default to one thread per core. The engine's networks are small (256-wide layers, minibatches of 32-64), so
extra threads only add synchronization, and with several runs on a machine (a sweep's workers, the calibration's
runs) they contend for the same cores: numpy's OpenBLAS on 2 threads took 2.6x as long per 32x256 @ 256x256
product as on one, beside two other runs on the project's 2-core machine (2026-12-18), which made a sweep job's
update 3-4x slower than the same run started with ``OMP_NUM_THREADS=1`` (``benchmarks/blas_threads.py``: one
calibrated HAT update 1.84 s on OpenBLAS's 2 threads, 0.62 s on one, alternated in one process at load 3). Every
run therefore sets both to its ``torch_threads`` (default 1).
"""

from __future__ import annotations

import torch


def limit_threads(n: int) -> None:
    """Run torch's intra-op pool and the BLAS libraries numpy uses (OpenBLAS, MKL, BLIS: through threadpoolctl) on
    ``n`` threads, for the rest of this process."""
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")
