"""Evaluating a run's policy: deterministic (or sampled) episodes with the task's own measures.

:func:`evaluate` is ``hatrl evaluate`` (writes ``eval.json``); :func:`evaluate_policy` writes nothing;
:func:`run_episodes` is the episode loop every evaluation and recording shares; :func:`periodic_evaluation` is
the training loop's (``--eval-every``), which leaves training untouched.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from hatrl.agent import Agent, load_agent
from hatrl.errors import ConfigError, StorageError, os_error_message
from hatrl.runs import check_writable, eval_file, load_checkpoint, read_config, write_eval
from hatrl.threads import limit_threads
from hatrl.vec import make_vector_env

if TYPE_CHECKING:
    from hatrl.algos.ppo import PPO


def periodic_evaluation(engine: PPO, envs: Any, episodes: int) -> dict[str, Any]:
    """:func:`run_episodes` of the training policy, deterministic, on ``envs`` (seeded 0 each time, so every
    evaluation sees the same episodes), leaving training untouched: every random generator the engine draws
    from (torch, numpy, python) is restored afterwards, and the normalizer is read, not updated."""
    import random

    states = (torch.get_rng_state(), np.random.get_state(), random.getstate())
    was_training = engine.policy.training
    try:
        return run_episodes(engine, envs, episodes, seed=0, deterministic=True)
    finally:
        engine.policy.train(was_training)
        torch.set_rng_state(states[0])
        np.random.set_state(states[1])
        random.setstate(states[2])


def _scalar_info(info: dict[str, Any]) -> dict[str, float]:
    """Env 0's numeric scalar entries of a vector env's info dict (``_key`` masks and arrays left out)."""
    out = {}
    for k, v in info.items():
        if k.startswith("_") or not isinstance(v, np.ndarray) or v.ndim != 1 or v.dtype.kind not in "fiub":
            continue
        mask = info.get("_" + k)
        if mask is None or bool(mask[0]):
            out[k] = float(v[0])
    return out


def _mean_dicts(rows: list[dict[str, float]]) -> dict[str, float]:
    """Per key, the mean over the rows that have it."""
    keys = sorted({k for r in rows for k in r})
    return {k: float(np.mean([r[k] for r in rows if k in r])) for k in keys}


def eval_destination(run_dir: str | Path, out: str | Path | None = None) -> Path | None:
    """Where :func:`evaluate` writes: ``out`` when given; else the run directory, unless it is a packed run
    (committed, shared: ``PACKED.json``), which an evaluation leaves as it is (``None``: nothing written)."""
    from hatrl.pack import PACKED

    if out is not None:
        return Path(out)
    return None if (Path(run_dir) / PACKED).exists() else Path(run_dir)


def evaluate(run_dir: str | Path, episodes: int = 10, seed: int = 0, deterministic: bool = True,
             task: str | None = None, env_kwargs: dict[str, Any] | None = None,
             out: str | Path | None = None) -> dict[str, Any]:
    """:func:`evaluate_policy`, then write the result to ``eval.json`` (``eval-<Name>.json`` for another
    ``task``) and append it to ``eval_history.jsonl``, in :func:`eval_destination` (``out``, made if missing;
    by default the run directory, but nothing into a packed one)."""
    run_dir = Path(run_dir)
    read_config(run_dir)  # a clear error for a directory that holds no run, before the write probe
    name = eval_file(task)
    dest = eval_destination(run_dir, out)
    made = dest is not None and not dest.exists()
    try:
        if made:
            try:
                dest.mkdir(parents=True)
            except OSError as e:
                raise StorageError(os_error_message(e, "creating", dest)) from e
        if dest is not None:
            check_writable(dest, name)  # before the episodes, not after them
        result = evaluate_policy(run_dir, episodes, seed, deterministic, task=task, env_kwargs=env_kwargs)
    except BaseException:
        if made:
            with contextlib.suppress(OSError):
                dest.rmdir()
        raise
    if dest is not None:
        write_eval(dest, result, name)
    return result


def evaluate_policy(run_dir: str | Path, episodes: int = 10, seed: int = 0, deterministic: bool = True,
                    task: str | None = None, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run ``episodes`` episodes of the run's policy (mean action unless not ``deterministic``) with its frozen
    observation normalizer; writes nothing. ``task`` (with ``env_kwargs``, default none) evaluates it on another
    task with the same observation and action spaces instead, e.g. a pretrained policy on its transfer task
    (how large the transfer gap is).

    Besides the returns, the result holds the task's own measures where its ``info`` has numeric scalars:
    ``reward_terms_mean`` (per-episode sums of the ``reward_*`` terms, e.g. progress vs healthy bonus) and
    ``info_at_end_mean`` (the other entries at each episode's last step, e.g. the ant's ``goals_reached``),
    each averaged over the episodes."""
    if episodes <= 0:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    ckpt = load_checkpoint(run_dir)
    if task is not None:
        from hatrl.transfer import check_same_robot
        from hatrl.vec import check_task

        check_task(task)
        check_same_robot(run_dir, cfg.task, cfg.env_kwargs, task, dict(env_kwargs or {}),
                         hint="evaluate it on a task of its own robot")
        cfg = dataclasses.replace(cfg, task=task, env_kwargs=dict(env_kwargs or {}))
    limit_threads(cfg.torch_threads)
    envs = make_vector_env(cfg.task, 1, "sync", cfg.env_kwargs)
    try:
        agent = load_agent(run_dir, envs, cfg=cfg, checkpoint=ckpt)
        result = run_episodes(agent, envs, episodes, seed, deterministic)
    finally:
        envs.close()
    return {"task": cfg.task, "method": cfg.method, "episodes": episodes, "seed": seed,
            "deterministic": deterministic, "env_steps_trained": ckpt["engine"]["counters"]["env_steps"], **result}


def run_episodes(engine: Agent | PPO, envs: Any, episodes: int, seed: int, deterministic: bool,
                 max_steps: int | None = None, on_step: Callable[..., None] | None = None,
                 cut_from: int = 0) -> dict[str, Any]:
    """``episodes`` episodes of ``engine``'s policy (its mean action when ``deterministic``) on the one-env
    vector env ``envs``, reset with ``seed``, through its observation normalizer (read only) and its fast-path
    kernels where it has them: a loaded run's :class:`~hatrl.agent.Agent`, or the training engine itself.

    ``max_steps`` cuts every episode from the ``cut_from``-th (0-based) on after that many steps (the next starts
    from a reset); the episodes before it run whole, as an evaluation's, so that episode ``cut_from`` is the one
    ``hatrl evaluate`` with this ``seed`` runs at that place. ``on_step(episode,
    t, episode_return, info, end)`` is called at every episode's start (``t`` 0, ``info`` empty) and after every
    step (``info``: env 0's scalar info; ``end``: the episode ended or was cut, and the env has already reset).

    Returns ``return_mean``, ``return_std``, ``length_mean``, ``returns``, ``reward_terms_mean`` (per-episode
    sums of the task's ``reward_*`` info terms, averaged), ``info_at_end_mean`` (the task's other numeric info at
    each episode's last step, e.g. ``goals_reached``, averaged), ``wall_s`` and ``time``."""
    t0 = time.perf_counter()
    with torch.no_grad():
        policy = engine.policy.eval()
        raw, _ = envs.reset(seed=seed)
        state = policy.initial_state(1)
        returns, lengths = [], []
        ep_ret, ep_len = 0.0, 0
        terms: list[dict[str, float]] = []  # per episode: sums of the task's reward_* info terms
        finals: list[dict[str, float]] = []  # per episode: the task's other numeric info at its last step
        ep_terms: dict[str, float] = {}
        if on_step is not None:
            on_step(0, 0, 0.0, {}, False)
        while len(returns) < episodes:
            obs = engine.obs_norm.normalize(raw)
            if engine.kernels is not None:  # the fast path (hatrl.kernels), as the engine's rollouts
                step = engine.kernels.act(obs, state, deterministic=deterministic)
            else:
                o = {k: torch.from_numpy(v) for k, v in obs.items()} if isinstance(obs, dict) \
                    else torch.from_numpy(obs)
                step = policy.act(o, state, deterministic=deterministic)
            a = np.clip(step.actions.numpy(), engine.act_low, engine.act_high)
            raw, r, term, trunc, info = envs.step(a)
            ep_ret += float(r[0])
            ep_len += 1
            end = term | trunc
            step_info = _scalar_info(info["final_info"] if end[0] and "final_info" in info else info)
            for k, v in step_info.items():
                if k.startswith("reward_"):
                    ep_terms[k] = ep_terms.get(k, 0.0) + v
            if max_steps is not None and ep_len >= max_steps and not end[0] and len(returns) >= cut_from:
                raw, _ = envs.reset()  # cut: the next episode starts fresh, as after an end
                end = np.ones_like(end)
            state = policy.reset_state(step.state, torch.from_numpy(end)) if step.state else step.state
            if on_step is not None:
                on_step(len(returns), ep_len, ep_ret, step_info, bool(end[0]))
            if end[0]:
                returns.append(ep_ret)
                lengths.append(ep_len)
                terms.append(ep_terms)
                finals.append({k: v for k, v in step_info.items() if not k.startswith("reward_")})
                ep_ret, ep_len, ep_terms = 0.0, 0, {}
                if on_step is not None and len(returns) < episodes:
                    on_step(len(returns), 0, 0.0, {}, False)
    return {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "length_mean": float(np.mean(lengths)), "returns": returns,
            "reward_terms_mean": _mean_dicts(terms), "info_at_end_mean": _mean_dicts(finals),
            "wall_s": time.perf_counter() - t0, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
