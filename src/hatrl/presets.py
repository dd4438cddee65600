"""Settings presets: the values a run gets for what its command does not set, from ``presets.toml`` (data).

A preset holds PPO fields, policy kwargs by policy family, pretraining method kwargs, a transfer's PPO by method and
per-task calibrations (the file's header says its layout). :func:`resolve` turns a preset, a task and a method into
the four dicts a :class:`~hatrl.config.TrainConfig` is built from; the command line fills only what it was not
given (:func:`hatrl.cli` ``_train_config``). Which preset applies by default: :func:`default_preset`.
"""

from __future__ import annotations

import copy
import tomllib
from functools import cache
from pathlib import Path
from typing import Any

from hatrl.errors import ConfigError

PRESETS_FILE = Path(__file__).with_name("presets.toml")
STANDARD_VERSIONS = ("standard-v1", "standard-v2")
"""The versions of the standard settings, oldest first (``standard`` is an alias of one of them): each a preset of
:data:`PRESETS_FILE` and a scale of its name (``docs/decisions/calibrated-settings.md``)."""
COMPOSITE_METHODS = frozenset({"hat", "mcp"})
"""The hatrl methods whose policy is the composite (:class:`~hatrl.policies.mcp.MCPPolicy`)."""


@cache
def _load() -> dict[str, Any]:
    with PRESETS_FILE.open("rb") as f:
        return tomllib.load(f)


def presets() -> dict[str, dict[str, Any]]:
    """Every preset by name, as written (a copy: callers may change it): an ``alias`` or ``base`` not followed
    (:func:`preset` follows them)."""
    return copy.deepcopy(_load())


def _merged(base: dict[str, Any], over: dict[str, Any], path: tuple[str, ...] = ()) -> dict[str, Any]:
    """``base`` with ``over``'s keys over it, tables merged key by key (a value that is not a table replaces). In
    a table of fields or kwargs (:data:`_FIELD_TABLES`) each value replaces whole: a version's ``group_lr`` is its
    own, not the base's groups with its own over them."""
    out = copy.deepcopy(base)
    fields = any(len(path) == len(pat) and all(q in ("*", k) for q, k in zip(pat, path, strict=True))
                 for pat in _FIELD_TABLES)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and not fields:
            out[k] = _merged(out[k], v, (*path, k))
        else:
            out[k] = copy.deepcopy(v)
    return out


_FIELD_TABLES = (("ppo",), ("family_ppo", "*"), ("policy", "*"), ("method", "*"), ("tasks", "*", "ppo"),
                 ("tasks", "*", "env"), ("tasks", "*", "policy", "*"), ("transfer", "*", "ppo"),
                 ("transfer", "*", "method"))
"""Where a preset's tables hold fields or kwargs (the file's header names them; ``*``: any name)."""


def canonical(name: str) -> str:
    """The preset that ``name`` stands for: itself, or the one its ``alias`` names (``standard`` is the current
    version of the standard settings, e.g. ``standard-v1``). What a run's config records, so that a run says which
    version made it after the alias moves on."""
    table, seen = _load(), [name]
    while True:
        if seen[-1] not in table:
            raise ConfigError(f"--preset {seen[-1]!r} is not a preset; choose one of: {', '.join(table)} "
                              "(see `hatrl presets`)" if len(seen) == 1 else
                              f"preset {seen[-2]!r}: its alias {seen[-1]!r} is not a preset ({PRESETS_FILE})")
        target = table[seen[-1]].get("alias")
        if target is None:
            return seen[-1]
        extra = set(table[seen[-1]]) - {"alias", "description"}
        if extra:
            raise ConfigError(f"preset {seen[-1]!r} is an alias of {target!r} and may set nothing else; it sets "
                              f"{sorted(extra)} ({PRESETS_FILE})")
        if target in seen:
            raise ConfigError(f"preset aliases form a cycle: {' -> '.join([*seen, target])} ({PRESETS_FILE})")
        seen.append(target)


def preset(name: str) -> dict[str, Any]:
    """The preset ``name`` (a copy), its ``alias`` followed and its ``base`` merged under it (a version that
    changes a few values of the one before: every key it does not set is the base's, tables merged key by key);
    a ConfigError names the presets when it is unknown."""
    table = _load()
    name = canonical(name)
    chain = [name]
    while "base" in table[chain[-1]]:
        b = table[chain[-1]]["base"]
        if b not in table:
            raise ConfigError(f"preset {chain[-1]!r}: its base {b!r} is not a preset ({PRESETS_FILE})")
        if b in chain or "alias" in table[b]:
            raise ConfigError(f"preset {chain[-1]!r}: base {b!r} must be a preset of its own values, not an alias "
                              f"nor one of {chain} ({PRESETS_FILE})")
        chain.append(b)
    out: dict[str, Any] = {}
    for n in reversed(chain):
        out = _merged(out, {k: v for k, v in table[n].items() if k != "base"})
    return out


def standard_version_of(task: str, method: str, n_envs: int, ppo: dict[str, Any]) -> str | None:
    """The version of the standard settings (:data:`STANDARD_VERSIONS`, the newest first) that a run of ``method`` on
    ``task`` with ``n_envs`` envs and PPO fields ``ppo`` was trained at, by its values: the one whose PPO for it
    (:func:`resolve`) ``ppo`` holds, at its env count; None if none (another preset, or values given). What a
    transfer's settings follow, so that a source of one version transfers at that version's settings whatever
    ``standard`` names now (runs record where their values came from only since versions exist, and the
    experiments' runs record no preset)."""
    for v in reversed(STANDARD_VERSIONS):
        r = resolve(v, task, method)
        if r["n_envs"] == n_envs and all(ppo.get(k) == val for k, val in r["ppo"].items()):
            return v
    return None


def policy_family(method: str) -> str:
    """``"composite"`` for a hatrl method in :data:`COMPOSITE_METHODS`, ``"flat"`` for the others (a Gaussian
    policy, Option-Critic's options, MLSH's sub-policies: networks of one Gaussian each)."""
    return "composite" if method in COMPOSITE_METHODS else "flat"


def task_short_name(task: str) -> str:
    """``"hatrl/WalkerTerrain-v0"`` -> ``"WalkerTerrain"``: the key of a task's entry in a preset."""
    name = task.split("/", 1)[1] if "/" in task else task
    return name.rsplit("-v", 1)[0] if "-v" in name else name


def default_preset(task: str) -> str:
    """``standard`` for hatrl's own tasks (their calibrated settings), ``sb3-defaults`` for every other id."""
    return "standard" if task.startswith("hatrl/") else "sb3-defaults"


def resolve(name: str, task: str, method: str, transfer: bool = False) -> dict[str, Any]:
    """The preset's values for a run of ``method`` on ``task``: ``{"ppo", "policy_kwargs", "method_kwargs",
    "env_kwargs", "transfer_ppo", "n_envs"}``. ``ppo``: the preset's common PPO, its policy family's
    (``family_ppo.<family>``, :func:`policy_family`) over it, the task's over both. A task's own entry wins over
    the preset's common values. For a
    transfer the networks come from the source run, so ``policy_kwargs`` is empty; ``method_kwargs`` are the
    transfer's (``transfer.<method>.method``) and ``transfer_ppo`` the PPO fields a transfer by ``method`` sets over
    the source run's (``transfer.<method>.ppo``). ``n_envs``: the preset's, else 1 (one for every task: the
    scales have one); one update is ``ppo.n_steps`` steps of each env."""
    p = preset(name)
    task_entry = p.get("tasks", {}).get(task_short_name(task), {})
    family = policy_family(method)
    n_envs = p.get("n_envs", 1)
    if "n_envs" in task_entry:  # the experiments' scales have one n_envs for every run
        raise ConfigError(f"preset {name!r}: n_envs is set for the whole preset, not for task "
                          f"{task_short_name(task)!r} ({PRESETS_FILE})")
    if not isinstance(n_envs, int) or isinstance(n_envs, bool) or n_envs < 1:
        raise ConfigError(f"preset {name!r}: n_envs must be an integer >= 1, got {n_envs!r} ({PRESETS_FILE})")
    return {
        "n_envs": n_envs,
        "ppo": {**p.get("ppo", {}), **p.get("family_ppo", {}).get(family, {}), **task_entry.get("ppo", {})},
        "policy_kwargs": {} if transfer else {**p.get("policy", {}).get(family, {}),
                                              **task_entry.get("policy", {}).get(family, {})},
        "method_kwargs": dict(p.get("transfer", {}).get(method, {}).get("method", {})) if transfer
        else dict(p.get("method", {}).get(method, {})),
        "env_kwargs": dict(task_entry.get("env", {})),
        "transfer_ppo": dict(p.get("transfer", {}).get(method, {}).get("ppo", {})) if transfer else {},
    }
