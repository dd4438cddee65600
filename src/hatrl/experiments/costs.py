"""What a job costs: the CPU throughput model (env steps per CPU-second by method, engine path and settings) that
orders a sweep's jobs (longest chains first), estimates ``--dry-run``'s CPU-hours and the ETA of methods not
measured yet. Where each figure was measured: ``benchmarks/results/experiment_costs.md``.
"""

from __future__ import annotations

from typing import Any

from hatrl.experiments.scales import CALIBRATED_POLICIES
from hatrl.presets import policy_family, preset

V1_MINIBATCH: int = preset("standard-v1")["ppo"]["minibatch_size"]
"""standard-v1's minibatch (32): what :data:`CALIBRATED_SPEEDUP`'s rates were measured at."""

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
rollout's segments, and at standard-v1's settings they learn worse (``hat_cost.md``); standard-v2 runs 8 envs with
its PPO retuned for them, priced at :data:`V2_THROUGHPUT`."""


_FLAT_CALIBRATED = {"gaussian": 0.72, "finetune": 0.72, "option-critic": 0.46, "mlsh": 0.58}
CALIBRATED_SPEEDUP: dict[tuple[str, bool], dict[str, float]] = {
    ("numpy-flat", False): {**_FLAT_CALIBRATED, "hat": 0.75, "mcp": 0.69},
    # Option-Critic's and MLSH's closed-form kernels: their measured ratio to the flat policy's CPU per env step
    # (benchmarks/results/experiment_costs.md says how each factor follows from benchmarks/results/method_cost.md)
    ("numpy", False): {**_FLAT_CALIBRATED, "hat": 1.03, "mcp": 0.96, "option-critic": 1.11, "mlsh": 1.34},
    ("numpy-flat", True): {**_FLAT_CALIBRATED, "gaussian": 0.92, "finetune": 0.92, "hat": 0.92, "mcp": 0.83},
    ("numpy", True): {**_FLAT_CALIBRATED, "gaussian": 0.92, "finetune": 0.92, "hat": 1.39, "mcp": 1.33},
}
"""Env steps per CPU-second at the calibrated settings (standard-v1's minibatch of
32 and :data:`~hatrl.experiments.scales.CALIBRATED_POLICIES`' 256x256 ReLU networks, the ``standard`` scale's), against
:data:`THROUGHPUT`'s (the default settings on the default path), by ``(--kernels, at least 8 envs)`` and method:
the composite's and the flat policy's measured side by side with the defaults in one run on one BLAS thread
(``benchmarks/results/hat_cost.md``), Option-Critic's and MLSH's relative to the flat policy's: on the closed-form
path measured side by side (``benchmarks/results/method_cost.md``), on the others from the standard sweep (their
autograd updates). How each factor was derived, and on which machine: ``benchmarks/results/experiment_costs.md``."""


_V2_FLAT = THROUGHPUT["gaussian"] * CALIBRATED_SPEEDUP[("numpy", False)]["gaussian"] / 0.64
V2_THROUGHPUT: dict[str, float] = {
    "gaussian": _V2_FLAT, "finetune": _V2_FLAT, "hat": _V2_FLAT / 1.28, "mcp": _V2_FLAT / 1.25,
    "option-critic": _V2_FLAT / 1.65, "mlsh": _V2_FLAT / 1.24,
}
"""Env steps per CPU-second of one job at standard-v2's settings (:func:`is_v2`: 8 envs x 64 steps, minibatch 128, 5
epochs, the calibrated networks, the closed-form kernels), by hatrl method: the flat policy at standard-v1's rate on
its path over 0.64, its cost at v2 against v1 measured side by side; the others at their cost relative to the flat
policy's at v2 in the same run (HAT 1.28x, MCP 1.25x, Option-Critic 1.65x, MLSH 1.24x:
``benchmarks/results/method_cost.md``, ``--settings env8``; the derivation:
``benchmarks/results/experiment_costs.md``)."""


def is_v2(config: dict[str, Any]) -> bool:
    """Whether a run's config trains at standard-v2's cost (:data:`V2_THROUGHPUT`): at least 8 envs, minibatch
    128, 5 epochs and its method's calibrated networks."""
    ppo = config.get("ppo", {})
    return (config.get("n_envs", 1) >= 8 and ppo.get("minibatch_size") == 128 and ppo.get("n_epochs") == 5
            and _calibrated_networks(config))


def _calibrated_networks(config: dict[str, Any]) -> bool:
    kwargs = config.get("policy_kwargs", {})
    calibrated = CALIBRATED_POLICIES[policy_family(config["method"])]
    return all(kwargs.get(k) == v for k, v in calibrated.items() if "hidden" in k)


def config_throughput(config: dict[str, Any]) -> float:
    """Env steps per CPU-second of one job run with ``config`` (``TrainConfig.to_dict()``): standard-v2's rate
    (:func:`is_v2`), else :func:`throughput` at its path, envs and whether it is calibrated."""
    if is_v2(config):
        return V2_THROUGHPUT.get(config["method"], min(V2_THROUGHPUT.values()))
    return throughput(config["method"], config.get("ppo", {}).get("kernels", "numpy-flat"),
                      config.get("n_envs", 1), calibrated=is_calibrated(config))


def throughput(method: str, kernels: str = "numpy-flat", n_envs: int = 1, calibrated: bool = False) -> float:
    """Env steps per CPU-second of one job of ``method`` run with ``--kernels kernels --n-envs n_envs``, at the
    calibrated settings (:data:`CALIBRATED_SPEEDUP`) when ``calibrated``, else at the defaults
    (:data:`THROUGHPUT`, :data:`FAST_PATH_SPEEDUP`)."""
    base = THROUGHPUT.get(method, min(THROUGHPUT.values()))
    table = CALIBRATED_SPEEDUP if calibrated else FAST_PATH_SPEEDUP
    return base * table.get((kernels, n_envs >= 8), {}).get(method, 1.0)


def is_calibrated(config: dict[str, Any]) -> bool:
    """Whether a run's config (``TrainConfig.to_dict()``) trains at the calibrated settings' cost:
    standard-v1's minibatch (:data:`V1_MINIBATCH`) and its method's calibrated networks
    (:data:`~hatrl.experiments.scales.CALIBRATED_POLICIES`). What decides the cost is the network widths and the
    minibatch; the learning rate, gamma and the like cost nothing. Not modelled: the epochs per update. The walker
    pair's runs (:data:`~hatrl.experiments.scales.WALKER_PPO`: 20 epochs at minibatch 32, 64x64 networks) are costed
    at the default settings' rates, which they match as measured (``benchmarks/results/experiment_costs.md``)."""
    return config.get("ppo", {}).get("minibatch_size") == V1_MINIBATCH and _calibrated_networks(config)
