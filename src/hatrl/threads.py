"""How many threads a run computes with: torch's intra-op pool and the BLAS library under numpy's matrix products.

Both default to one thread per core. The engine's networks are small (256-wide layers, minibatches of 32-64), so
extra threads only add synchronization, and with several runs on a machine (a sweep's workers, the calibration's
runs) they contend for the same cores (measured: ``benchmarks/results/blas_threads.md``). Every run therefore
sets both to its ``torch_threads`` (default 1).
"""

from __future__ import annotations

import torch


def limit_threads(n: int) -> None:
    """Run torch's intra-op pool and the BLAS libraries numpy uses (OpenBLAS, MKL, BLIS: through threadpoolctl) on
    ``n`` threads, for the rest of this process."""
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")
