"""What a job costs: the CPU throughput model (env steps per CPU-second by method, engine path and settings) that
orders a sweep's jobs (longest chains first), estimates ``--dry-run``'s CPU-hours and the ETA of methods not
measured yet. Where each figure was measured: ``benchmarks/results/experiment_costs.md``.
"""

from __future__ import annotations

from typing import Any

from hatrl.experiments.scales import CALIBRATED_POLICIES, CALIBRATED_PPO
from hatrl.presets import policy_family

THROUGHPUT: dict[str, float] = {
    "gaussian": 2380.0, "finetune": 2380.0, "hat": 940.0, "mcp": 980.0, "option-critic": 680.0, "mlsh": 740.0,
    "rollout": 1500.0,
}
"""Env steps per CPU second of one job (one worker, one torch thread) on the ant, by hatrl method (CPU time, so
a shared machine's load does not enter), on the ``--kernels numpy-flat`` path (one env; other paths
multiply them by :data:`FAST_PATH_SPEEDUP`, :func:`throughput`); where each figure was measured:
``benchmarks/results/experiment_costs.md``. Used for the job order (longest chains first), ``--dry-run``'s cost
estimate and the ETA of methods not measured yet; the live view's ETA otherwise uses the rates measured during
the sweep."""

FAST_PATH_SPEEDUP: dict[tuple[str, bool], dict[str, float]] = {
    ("numpy", False): {"hat": 1.25, "mcp": 1.17},
    ("numpy-flat", True): {"gaussian": 1.47, "finetune": 1.47, "hat": 1.38, "mcp": 1.34},
    ("numpy", True): {"gaussian": 1.47, "finetune": 1.47, "hat": 1.87, "mcp": 1.82},
}
"""The engine's fast paths' env steps per CPU-second against :data:`THROUGHPUT`'s, by ``(--kernels, at least 8
envs)`` and method (others: 1), measured side by side at the default sizes and PPO settings on one BLAS thread
(``benchmarks/results/hat_cost.md``; how each factor was derived: ``benchmarks/results/experiment_costs.md``). The
closed-form composite gradient (``numpy``) changes float32 rounding only; 8 envs of ``n_steps / 8`` change the
rollout's segments, and at the calibrated settings they learn worse (``hat_cost.md``), so no scale uses them."""


_FLAT_CALIBRATED = {"gaussian": 0.72, "finetune": 0.72, "option-critic": 0.46, "mlsh": 0.58}
CALIBRATED_SPEEDUP: dict[tuple[str, bool], dict[str, float]] = {
    ("numpy-flat", False): {**_FLAT_CALIBRATED, "hat": 0.75, "mcp": 0.69},
    # Option-Critic's and MLSH's closed-form kernels: their measured ratio to the flat policy's CPU per env step
    # (benchmarks/results/experiment_costs.md says how each factor follows from benchmarks/results/method_cost.md)
    ("numpy", False): {**_FLAT_CALIBRATED, "hat": 1.03, "mcp": 0.96, "option-critic": 1.11, "mlsh": 1.34},
    ("numpy-flat", True): {**_FLAT_CALIBRATED, "gaussian": 0.92, "finetune": 0.92, "hat": 0.92, "mcp": 0.83},
    ("numpy", True): {**_FLAT_CALIBRATED, "gaussian": 0.92, "finetune": 0.92, "hat": 1.39, "mcp": 1.33},
}
"""Env steps per CPU-second at the calibrated settings (:data:`~hatrl.experiments.scales.CALIBRATED_PPO`'s minibatch of
32 and :data:`~hatrl.experiments.scales.CALIBRATED_POLICIES`' 256x256 ReLU networks, the ``standard`` scale's), against
:data:`THROUGHPUT`'s (the default settings on the default path), by ``(--kernels, at least 8 envs)`` and method:
the composite's and the flat policy's measured side by side with the defaults in one run on one BLAS thread
(``benchmarks/results/hat_cost.md``), Option-Critic's and MLSH's relative to the flat policy's: on the closed-form
path measured side by side (``benchmarks/results/method_cost.md``), on the others from the standard sweep (their
autograd updates). How each factor was derived, and on which machine: ``benchmarks/results/experiment_costs.md``."""


def throughput(method: str, kernels: str = "numpy-flat", n_envs: int = 1, calibrated: bool = False) -> float:
    """Env steps per CPU-second of one job of ``method`` run with ``--kernels kernels --n-envs n_envs``, at the
    calibrated settings (:data:`CALIBRATED_SPEEDUP`) when ``calibrated``, else at the defaults
    (:data:`THROUGHPUT`, :data:`FAST_PATH_SPEEDUP`)."""
    base = THROUGHPUT.get(method, min(THROUGHPUT.values()))
    table = CALIBRATED_SPEEDUP if calibrated else FAST_PATH_SPEEDUP
    return base * table.get((kernels, n_envs >= 8), {}).get(method, 1.0)


def is_calibrated(config: dict[str, Any]) -> bool:
    """Whether a run's config (``TrainConfig.to_dict()``) trains at the calibrated settings' cost: the calibrated
    minibatch and its method's calibrated networks (:data:`~hatrl.experiments.scales.CALIBRATED_POLICIES`). What decides
    the cost is the network widths and the minibatch; the learning rate, gamma and the like cost nothing. Not modelled:
    the epochs per update. The walker pair's runs (:data:`~hatrl.experiments.scales.WALKER_PPO`: 20 epochs at minibatch
    32, 64x64 networks) are costed at the default settings' rates, which they match as measured
    (``benchmarks/results/experiment_costs.md``)."""
    ppo, kwargs = config.get("ppo", {}), config.get("policy_kwargs", {})
    calibrated = CALIBRATED_POLICIES[policy_family(config["method"])]
    return (ppo.get("minibatch_size") == CALIBRATED_PPO["minibatch_size"]
            and all(kwargs.get(k) == v for k, v in calibrated.items() if "hidden" in k))
