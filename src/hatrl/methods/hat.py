"""HAT and MCP, the methods: where each piece of HAT lives, its defaults, and its pretraining and transfer.

To follow HAT top to bottom in one file (the policy, ``J_RL + alpha DR + beta UR``, the transfer's start and
alternation), read :mod:`hatrl.methods.hat_reference`: plain torch, checked against the engine's loss, both of
its gradients and its schedule (``tests/test_hat_reference.py``). This module registers the methods the engine
runs.

HAT (Tseng et al., AAAI 2021) is three things, and MCP (Peng et al. 2019) shares the first:

* **the policy**: MCP's multiplicative composite of k Gaussian primitives under a gating network,
  :class:`~hatrl.policies.mcp.MCPPolicy` (one class for both methods: they differ in the objective and the
  transfer, not in the network);
* **the pretraining objective** ``J_RL + alpha * DR + beta * UR``: the regularizers are pure losses in
  :mod:`hatrl.algos.regularizers`, with the bound on DR and its reasons; HAT's coefficients are defined here;
* **the transfer**: the alternation of gating-only and primitives-only updates, a
  :class:`~hatrl.algos.schedules.Alternating` schedule built here.

Pretraining (``hatrl train``) trains every group end to end:

* ``hat``: J_RL + alpha * DR + beta * UR, with :data:`HAT_PRETRAIN_KWARGS`;
* ``mcp``: J_RL only (alpha = beta = 0, MCP's own pretraining).

Both log the composite's diagnostics under ``hat/`` in ``progress.csv`` (``hat/dr``, ``hat/ur``,
``hat/weight_<i>``, ...; :meth:`MCPPolicy.auxiliary_loss` and :meth:`MCPPolicy.rollout_diagnostics` list
them): an MCP run measures DR and UR without optimizing
them, so the two methods' primitives compare on the same columns. The keys keep the ``hat/`` name that existing
run directories and the readers of their ``progress.csv`` use.

Transfer (``hatrl transfer --from RUN``, or :func:`hatrl.train.train` with ``init_from``) keeps the source run's
primitives and its state normalizer, builds a fresh gating network phi and a fresh critic, and optimizes J_RL
only:

* ``hat``: alternates — ``period`` updates train the gating (primitives frozen), then ``period`` updates train the
  primitives (gating frozen), and so on, starting with the gating;
* ``mcp``: the primitives stay frozen throughout; gating and critic train (the MCP baseline).

Defaults (the paper's supplementary, which would hold its values, is not public; the reasons and measurements:
``docs/decisions/hat-regularizers.md`` for the pretraining, ``docs/decisions/hat-transfer.md`` for the transfer,
``docs/decisions/transfer-settings.md`` for the standard preset's transfer settings):

* ``alpha = beta = 0.01`` (:data:`DEFAULT_ALPHA`, :data:`DEFAULT_BETA`); ``kl_max``, ``ur_mode``: the
  regularizers' own defaults (:mod:`hatrl.algos.regularizers`);
* ``period = 5`` PPO updates per phase (:data:`DEFAULT_PERIOD`); ``period_unit="step"`` counts minibatch gradient
  steps instead, the paper's wording (the phases then alternate inside each update, on one batch);
* the gating is re-initialized on transfer (``keep_gating=False``: the paper's re-initialized phi;
  ``keep_gating=True`` with ``keep_goal_norm=True`` is our ``hat-keep`` variant), and so is the critic by default
  (``keep_critic=False``; the ``standard`` preset keeps it); the critic trains in both phases;
* the fresh gating starts with every gate at ``gating_init_weight`` (``gating_start="uniform"``); with
  ``gating_start="source-blend"`` its output bias starts it at the source gating's average blend instead (the
  mean of the source run's logged ``hat/weight_i`` over its last :data:`SOURCE_BLEND_UPDATES` updates), every
  other gating weight as fresh: still a re-initialized phi, started where the source's gates were on average
  (the ``standard`` preset's for HAT since it measured faster transfers: ``docs/decisions/transfer-settings.md``);
* the goal statistics of the observation normalizer restart (``keep_goal_norm=False``), the state statistics are
  kept (:func:`~hatrl.methods.registry.keep_state_stats`): the primitives were trained on states normalized by
  them.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import gymnasium as gym

from hatrl.algos.regularizers import DEFAULT_KL_MAX, DEFAULT_UR_MODE, check_settings
from hatrl.algos.schedules import Alternating, Fixed, Schedule
from hatrl.errors import ConfigError
from hatrl.methods.registry import Method, keep_state_stats, register_method
from hatrl.policies.base import Policy
from hatrl.policies.composite_config import CompositeConfig, check_removed_options
from hatrl.policies.mcp import MCPPolicy

DEFAULT_ALPHA = 0.01
"""HAT's DR coefficient (``docs/decisions/hat-regularizers.md``)."""
DEFAULT_BETA = 0.01
"""HAT's UR coefficient: the scale of PPO's entropy bonus (UR is an entropy)."""
DEFAULT_PERIOD = 5
"""PPO updates per phase of HAT's transfer alternation (see the module docstring)."""

HAT_PRETRAIN_KWARGS = {"alpha": DEFAULT_ALPHA, "beta": DEFAULT_BETA, "kl_max": DEFAULT_KL_MAX,
                       "ur_mode": DEFAULT_UR_MODE}
"""``hatrl train --method hat --method-kwargs`` and their defaults."""
GATING_STARTS = ("uniform", "source-blend")
"""Where a transfer's fresh gating starts (``gating_start``): every gate at ``gating_init_weight``, or at the
source gating's average blend (:func:`source_gate_blend`)."""
SOURCE_BLEND_UPDATES = 20
"""The source run's last updates whose logged gate weights :func:`source_gate_blend` averages (~10k env steps of
the finished pretraining's rollouts at 512 steps per update)."""
MCP_TRANSFER_KWARGS = {"keep_critic": False, "keep_goal_norm": False, "keep_gating": False,
                       "gating_start": "uniform"}
"""``hatrl transfer --method mcp --method-kwargs`` and their defaults (see the module docstring)."""
HAT_TRANSFER_KWARGS = {"period": DEFAULT_PERIOD, "period_unit": "update", **MCP_TRANSFER_KWARGS}
"""``hatrl transfer --method hat --method-kwargs``: MCP's, and the alternation ``period`` in ``period_unit``s
(``update``: PPO updates, the default; ``step``: minibatch gradient steps, the paper's wording)."""
_REGULARIZER_KWARGS = tuple(HAT_PRETRAIN_KWARGS)


def _mcp_policy(obs_space: gym.Space, act_space: gym.spaces.Box, policy_kwargs: dict[str, Any],
                method_kwargs: dict[str, Any]) -> Policy:
    reg = {k: method_kwargs[k] for k in _REGULARIZER_KWARGS if k in method_kwargs}
    clash = set(reg) & set(policy_kwargs)
    if clash:
        raise ConfigError(f"give {sorted(clash)} in --method-kwargs, not --policy-kwargs")
    if reg:  # pretraining: HAT's coefficients come from --method-kwargs, so their errors name it
        try:
            check_settings(**{**HAT_PRETRAIN_KWARGS, **reg})
        except ConfigError as e:
            raise ConfigError(f"bad --method-kwargs for the HAT policy: {e}") from None
    try:
        check_removed_options(policy_kwargs)  # a saved run config may still name one
        # transfer: reg is empty, alpha = beta = 0
        return MCPPolicy(obs_space, act_space, CompositeConfig(**policy_kwargs, **reg))
    except TypeError as e:
        raise ConfigError(f"bad --policy-kwargs for the MCP/HAT policy: {e}") from e
    except ValueError as e:
        raise ConfigError(f"bad MCP/HAT settings: {e}") from e


def _check_removed_kwargs(method_kwargs: dict[str, Any]) -> None:
    """HAT's regularizer settings that were removed (:data:`~hatrl.policies.composite_config.REMOVED_OPTIONS`):
    one ConfigError that says so, instead of an unknown key."""
    try:
        check_removed_options(method_kwargs, method="hat")
    except TypeError as e:
        raise ConfigError(f"--method-kwargs of the HAT method: {e}") from None


def _init_from_primitives(policy: Policy, source: dict[str, Any], kwargs: dict[str, Any]) -> None:
    """Load the source's primitives (checked: state/action sizes, k, architecture, log-std bounds); the gating is
    the fresh one this policy was built with (re-initialized phi); the critic too unless ``keep_critic``."""
    assert isinstance(policy, MCPPolicy)
    policy.load_primitives(source)
    for name in ("critic", "gating"):
        if not kwargs.get(f"keep_{name}"):
            continue
        module = getattr(policy, name)
        theirs = {k[len(name) + 1:]: v for k, v in source.items() if k.startswith(name + ".")}
        if any(theirs.get(k) is None or theirs[k].shape != v.shape for k, v in module.state_dict().items()):
            raise ValueError(f"keep_{name}: the source {name} does not fit (the goal sizes or its layers differ); "
                             f"drop keep_{name}")
        module.load_state_dict(theirs)


def source_gate_blend(src: Path, updates: int = SOURCE_BLEND_UPDATES) -> list[float]:
    """The source gating's average weight per primitive: its logged ``hat/weight_i`` (each the mean gate over one
    update's rollout), averaged over the last ``updates`` rows of ``src/progress.csv`` that log them."""
    path = Path(src) / "progress.csv"
    rows: list[dict[str, str]] = []
    if path.exists():
        with path.open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("hat/weight_0") not in (None, "", "nan")][-updates:]
    if not rows:
        raise ValueError(f"gating_start='source-blend' starts the gates at the source gating's logged average "
                         f"weights, and {path} logs none (hat/weight_i): transfer from a HAT or MCP pretraining's "
                         "run directory, or give gating_start='uniform'")
    k = sum(1 for key in rows[0] if key.startswith("hat/weight_") and key[len("hat/weight_"):].isdigit())
    return [sum(float(r[f"hat/weight_{i}"]) for r in rows) / len(rows) for i in range(k)]


def _start_gates(policy: Policy, src: Path, kwargs: dict[str, Any]) -> None:
    """``gating_start``: the fresh gating's output bias at the source's average blend (see the module docstring)."""
    assert isinstance(policy, MCPPolicy)
    _check_gating_start(kwargs)
    if kwargs["gating_start"] == "source-blend":
        blend = source_gate_blend(src)
        if len(blend) != policy.n_primitives:
            raise ValueError(f"the source run logs {len(blend)} gate weights, this policy has {policy.n_primitives} "
                             "primitives")
        policy.start_gates_at([min(max(w, 1e-4), 1.0 - 1e-4) for w in blend])


def _check_gating_start(kw: dict[str, Any]) -> None:
    start = kw.get("gating_start", "uniform")
    if start not in GATING_STARTS:
        raise ValueError(f"gating_start must be one of {', '.join(map(repr, GATING_STARTS))}, got {start!r}")
    if start != "uniform" and kw.get("keep_gating"):
        raise ValueError("gating_start starts a fresh gating; keep_gating keeps the source's: give one of them")


def _mcp_transfer_schedule(kw: dict[str, Any]) -> Schedule:
    _check_gating_start(kw)
    return Fixed(("gating", "critic"))


def _obs_stats(kwargs: dict[str, Any], keys: frozenset[str]) -> set[str]:
    """The state statistics, and with ``keep_goal_norm`` the goal's too (see the module docstring)."""
    return set(keys) if kwargs["keep_goal_norm"] else keep_state_stats(kwargs, keys)


def _hat_transfer_schedule(kw: dict[str, Any]) -> Schedule:
    _check_gating_start(kw)
    period, unit = kw["period"], kw.get("period_unit", "update")
    if unit not in ("update", "step"):
        raise ValueError(f"period_unit must be 'update' (PPO updates) or 'step' (minibatch gradient steps), got "
                         f"{unit!r}")
    if not isinstance(period, int) or isinstance(period, bool) or period < 1:
        what = "PPO updates" if unit == "update" else "minibatch gradient steps"
        raise ValueError(f"period must be a positive integer number of {what}, got {period!r}")
    return Alternating(period=period, phases=(("gating", "critic"), ("primitives", "critic")),
                       names=("gating", "primitives"), unit=unit)


register_method(Method(
    name="hat",
    summary="HAT: MCP primitives pretrained with diversity (DR) and utilization (UR) regularizers; transfer "
            "alternates gating-only and primitives-only updates",
    make_policy=_mcp_policy,
    make_schedule=lambda kw: Schedule(),
    method_kwargs=HAT_PRETRAIN_KWARGS,
    transfer_kwargs=HAT_TRANSFER_KWARGS,
    transfer_schedule=_hat_transfer_schedule,
    transfer_init=_init_from_primitives,
    transfer_start=_start_gates,
    transfer_obs_stats=_obs_stats,
    transfer_from=("hat", "mcp"),
    check_removed=_check_removed_kwargs,
))

register_method(Method(
    name="mcp",
    summary="MCP: the same composite policy pretrained on J_RL only; transfer trains a new gating over frozen "
            "primitives",
    make_policy=_mcp_policy,
    make_schedule=lambda kw: Schedule(),
    method_kwargs={},
    transfer_kwargs=MCP_TRANSFER_KWARGS,
    transfer_schedule=_mcp_transfer_schedule,
    transfer_init=_init_from_primitives,
    transfer_start=_start_gates,
    transfer_obs_stats=_obs_stats,
    transfer_from=("mcp", "hat"),
))
