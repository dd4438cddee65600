"""The method registry: :class:`Method` and the lookup functions. Methods register themselves from their own
modules in :mod:`hatrl.methods`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from hatrl.algos.schedules import Schedule
from hatrl.errors import ConfigError
from hatrl.policies.base import Policy

PolicyFactory = Callable[[gym.Space, gym.spaces.Box, dict[str, Any], dict[str, Any]], Policy]
ScheduleFactory = Callable[[dict[str, Any]], Schedule]
# (target policy, source policy state_dict, method kwargs) -> None; loads what the method keeps, re-initializes
# the rest, and raises ValueError (with the reason) when the source cannot initialize the target.
TransferInit = Callable[[Policy, dict[str, Any], dict[str, Any]], None]
# (target policy, the source run's directory, method kwargs) -> None; after TransferInit: what a transfer takes from
# the source run beyond its parameters (its logs), raising ValueError (with the reason) when it cannot.
TransferStart = Callable[[Policy, Path, dict[str, Any]], None]
# (method kwargs, the target's observation-normalizer keys) -> the keys whose statistics come from the source run.
TransferObsStats = Callable[[dict[str, Any], frozenset[str]], set[str]]


def keep_state_stats(kwargs: dict[str, Any], keys: frozenset[str]) -> set[str]:
    """The default :attr:`Method.transfer_obs_stats`: the ``state`` statistics are kept (the kept networks were
    trained on states normalized by them; changing them would change what those networks see), every other key
    (the task information ``goal``, whose distribution is what a transfer changes) restarts."""
    return {"state"} & keys


@dataclass(frozen=True)
class Method:
    """One entry of ``hatrl methods``.

    Attributes:
        name: the ``--method`` value.
        summary: one line for ``hatrl methods``.
        make_policy: ``(obs_space, act_space, policy_kwargs, method_kwargs) -> Policy``.
        make_schedule: ``method_kwargs -> Schedule`` for ``hatrl train`` (pretraining / from scratch).
        method_kwargs: the keys ``--method-kwargs`` accepts for ``hatrl train``, with their defaults.
        transfer_kwargs: the keys ``--method-kwargs`` accepts for ``hatrl transfer``, with their defaults.
        transfer_schedule: ``method_kwargs -> Schedule`` for ``hatrl transfer``; None: no transfer variant.
        transfer_init: how a transfer initializes the policy from the source run's parameters.
        transfer_start: after ``transfer_init``, what a transfer takes from the source run's directory beyond its
            parameters (HAT's and MCP's fresh gates started at the source gating's logged average blend); None:
            nothing.
        transfer_obs_stats: which observation-normalizer keys of a Dict observation a transfer takes from the
            source run (:func:`keep_state_stats` unless the method says otherwise); a Box observation keeps its
            statistics.
        transfer_from: the methods whose runs this method can transfer from.
        from_scratch: False for transfer-only methods (``hatrl train`` refuses them; e.g. finetune, which is
            gaussian's transfer).
        check_removed: ``given kwargs -> None``, a ConfigError for a kwarg the method once took and has removed
            (what it computes instead, how to fix the config), before an unknown key is reported as such.

    :func:`hatrl.train.train` calls the transfer hooks (through :func:`hatrl.transfer.init_transfer`), so the
    Python API and ``hatrl transfer`` do the same.
    """

    name: str
    summary: str
    make_policy: PolicyFactory
    make_schedule: ScheduleFactory
    method_kwargs: dict[str, Any] = field(default_factory=dict)
    transfer_kwargs: dict[str, Any] = field(default_factory=dict)
    transfer_schedule: ScheduleFactory | None = None
    transfer_init: TransferInit | None = None
    transfer_start: TransferStart | None = None
    transfer_obs_stats: TransferObsStats = keep_state_stats
    transfer_from: tuple[str, ...] = ()
    from_scratch: bool = True
    check_removed: Callable[[dict[str, Any]], None] | None = None

    def resolve_kwargs(self, given: dict[str, Any], transfer: bool = False) -> dict[str, Any]:
        """``given`` over the defaults of the phase; unknown keys are a ConfigError naming the accepted ones.

        Also what a run's recorded kwargs read as (:func:`hatrl.runs.read_config`): a run records every resolved
        kwarg when it is created (:func:`hatrl.train.train`), so a later change of a default does not change it
        when resumed, extended or evaluated; a kwarg its config does not record (one added since) takes today's
        default. Hence the rule for changing this registry: a new kwarg's default is the value that keeps what
        runs without it did (``period_unit``), and a default that changes is first written into the run
        directories that relied on it (DR's bound, 2 -> 10: ``tools/restamp_removed_options.py``)."""
        defaults = self.transfer_kwargs if transfer else self.method_kwargs
        if self.check_removed is not None:
            self.check_removed(given)
        unknown = set(given) - set(defaults)
        if unknown:
            cmd = "transfer" if transfer else "train"
            raise ConfigError(f"--method-kwargs of `hatrl {cmd} --method {self.name}` accepts "
                              f"{sorted(defaults) or 'nothing'}, got unknown {sorted(unknown)}")
        return {**defaults, **given}

    def schedule(self, kwargs: dict[str, Any], transfer: bool) -> Schedule:
        if not transfer:
            return self.make_schedule(kwargs)
        assert self.transfer_schedule is not None
        return self.transfer_schedule(kwargs)


METHODS: dict[str, Method] = {}


def register_method(method: Method) -> None:
    METHODS[method.name] = method


def get_method(name: str, transfer: bool = False) -> Method:
    if name not in METHODS:
        raise ConfigError(f"unknown --method {name!r}; choose one of: {', '.join(sorted(METHODS))}")
    m = METHODS[name]
    if transfer and m.transfer_init is None:
        ok = sorted(k for k, v in METHODS.items() if v.transfer_init is not None)
        raise ConfigError(f"--method {name!r} has no transfer variant; `hatrl transfer` takes: {', '.join(ok)}")
    if not transfer and not m.from_scratch:
        ok = sorted(k for k, v in METHODS.items() if v.from_scratch)
        raise ConfigError(f"--method {name!r} is transfer-only (use `hatrl transfer`); `hatrl train` takes: "
                          f"{', '.join(ok)}")
    return m
