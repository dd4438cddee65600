"""Run a training job end to end (run directory, envs, policy, engine, checkpoints) and evaluate runs."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from hatrl.algos.ppo import PPO
from hatrl.config import TrainConfig
from hatrl.errors import ConfigError, NonFiniteError, StorageError
from hatrl.methods import get_method
from hatrl.runs import (
    CHECKPOINT,
    RunDir,
    check_writable,
    discard_unstarted,
    eval_file,
    load_checkpoint,
    read_config,
    write_eval,
)
from hatrl.vec import make_vector_env


def build(cfg: TrainConfig, n_envs: int | None = None, vector: str | None = None,
          full_info: bool = True) -> tuple[PPO, Any]:
    """Envs, policy and engine for ``cfg`` (not yet reset or loaded). ``cfg.init_from`` selects the method's
    transfer schedule. ``full_info`` False: the envs' info holds only what the engine reads (training)."""
    transfer = cfg.init_from is not None
    method = get_method(cfg.method, transfer=transfer)
    method_kwargs = method.resolve_kwargs(cfg.method_kwargs, transfer)
    envs = make_vector_env(cfg.task, n_envs or cfg.n_envs, vector or cfg.vector, cfg.env_kwargs, full_info)
    try:
        torch.manual_seed(cfg.seed)  # the policy's initial parameters follow the seed too
        policy = method.make_policy(envs.single_observation_space, envs.single_action_space,
                                    dict(cfg.policy_kwargs), method_kwargs)
        try:
            schedule = method.schedule(method_kwargs, transfer)
        except ValueError as e:
            raise ConfigError(f"bad --method-kwargs for {cfg.method!r}: {e}") from e
        engine = PPO(cfg, policy, envs, schedule)
    except Exception:
        envs.close()
        raise
    return engine, envs


def check_transfer_source(cfg: TrainConfig) -> dict[str, Any]:
    """The source run's checkpoint, after checking that ``cfg.method`` can transfer from that run's method."""
    src = Path(cfg.init_from)
    src_cfg = read_config(src)
    method = get_method(cfg.method, transfer=True)
    if src_cfg.method not in method.transfer_from:
        raise ConfigError(f"--method {cfg.method!r} transfers from runs of {', '.join(method.transfer_from)}; "
                          f"{src} is a {src_cfg.method!r} run")
    return load_checkpoint(src)


def init_transfer(cfg: TrainConfig, engine: PPO) -> None:
    """Initialize a transfer run's policy and observation normalizer from the source run ``cfg.init_from``.

    The method decides which parameters it keeps (:attr:`Method.transfer_init`). Normalizer: the ``state``
    statistics are kept (the kept networks were trained on states normalized by them; changing them would change
    what those networks see), every other Dict key (the task information ``goal``, whose distribution is what the
    transfer changes) restarts unless the method's ``keep_goal_norm`` is set; a Box-observation task keeps all.
    During the transfer a key's statistics stay fixed in every update that freezes a group reading it
    (:meth:`~hatrl.algos.ppo.PPO.frozen_obs_keys`): MCP's and MLSH's state statistics never move, HAT's state
    statistics never move and its goal statistics adapt in the gating phases. The reward scaler and Adam start
    fresh.
    """
    src = Path(cfg.init_from)
    ckpt = check_transfer_source(cfg)
    src_cfg = read_config(src)
    method = get_method(cfg.method, transfer=True)
    s_obs, s_act = ckpt["observation_space"], ckpt["action_space"]
    t_obs, t_act = engine.envs.single_observation_space, engine.envs.single_action_space
    if s_act.shape != t_act.shape:
        raise ConfigError(f"cannot transfer from {src} ({src_cfg.task}, action size {s_act.shape}) to {cfg.task} "
                          f"(action size {t_act.shape}): the morphologies differ")
    s_state = s_obs["state"].shape if isinstance(s_obs, gym.spaces.Dict) else s_obs.shape
    t_state = t_obs["state"].shape if isinstance(t_obs, gym.spaces.Dict) else t_obs.shape
    if s_state != t_state:
        raise ConfigError(f"cannot transfer from {src} ({src_cfg.task}, state size {s_state}) to {cfg.task} "
                          f"(state size {t_state}): the primitives read the state, so it must match")
    try:
        method.transfer_init(engine.policy, ckpt["engine"]["policy"],
                              method.resolve_kwargs(cfg.method_kwargs, transfer=True))
    except ValueError as e:
        raise ConfigError(f"cannot transfer from {src}: {e}") from e
    norm = ckpt["engine"]["obs_norm"]
    kwargs = method.resolve_kwargs(cfg.method_kwargs, transfer=True)
    if engine.obs_norm.is_dict:
        keep_keys = set(engine.obs_norm.stats) if kwargs.get("keep_goal_norm") else {"state"}
        keep = {k: v for k, v in norm.items() if k in keep_keys and k in engine.obs_norm.stats}
    else:
        keep = norm if "" in norm else {}
    try:
        engine.obs_norm.load_state_dict(keep)
    except (KeyError, ValueError) as e:
        raise ConfigError(f"cannot transfer the observation normalizer of {src}: {e}") from e


def checkpoint_payload(cfg: TrainConfig, engine: PPO) -> dict[str, Any]:
    from hatrl import __version__

    envs = engine.envs
    return {"engine": engine.state_dict(), "config": cfg.to_dict(), "hatrl_version": __version__,
            "observation_space": envs.single_observation_space, "action_space": envs.single_action_space}


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True) -> Path:
    """Train ``cfg`` into run directory ``out`` (or continue it with ``resume``). Returns the run path."""
    out = Path(out)
    run: RunDir | None = None
    if resume and discard_unstarted(out):  # killed before its first checkpoint: nothing to continue, start over
        resume = False
    if resume:
        run = RunDir.open_resume(out, cfg)
    else:
        RunDir.check_creatable(out)
        if cfg.init_from is not None:
            if Path(cfg.init_from).resolve() == out.resolve():
                raise ConfigError("--from and --out are the same directory; transfer into a new --out")
            check_transfer_source(cfg)  # fail before building anything when the source is unusable
    torch.set_num_threads(cfg.torch_threads)
    engine, envs = build(cfg, full_info=False)  # validates the task, method and kwargs before anything is written
    made_dir = not out.exists()
    try:
        if resume and (out / CHECKPOINT).exists():
            engine.load_state_dict(load_checkpoint(out)["engine"])
        else:
            if cfg.init_from is not None:
                init_transfer(cfg, engine)  # raises on incompatible runs, before the run directory exists
            engine.reset(cfg.seed)
        if run is None:
            run = RunDir.create(out, cfg)
        for stale in out.glob(CHECKPOINT + ".*.tmp"):  # torn writes of a killed run
            stale.unlink()
        total = cfg.num_updates
        if engine.update_idx >= total:
            print(f"{out}: already complete ({engine.update_idx}/{total} updates)", file=sys.stderr)
            return out
        run.open_progress(keep_updates=engine.update_idx)
        run.open_evals(keep_updates=engine.update_idx)
        _loop(cfg, engine, run, total, progress)
    except BaseException:  # a run that dies before its first checkpoint leaves nothing to block the retry
        if run is not None:
            run.close()
        discard_unstarted(out, remove_dir=made_dir)
        raise
    finally:
        if run is not None:
            run.close()
        envs.close()
    return out


def _loop(cfg: TrainConfig, engine: PPO, run: RunDir, total: int, progress: bool) -> None:
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total * cfg.batch_size, initial=engine.env_steps, unit="step", dynamic_ncols=True,
                   desc=Path(run.path).name, file=sys.stderr, mininterval=1.0)
    last_good = engine.update_idx if (run.path / CHECKPOINT).exists() else None
    eval_envs = make_vector_env(cfg.task, 1, "sync", cfg.env_kwargs) if cfg.eval_every else None

    def kept() -> str:
        return (f"the last good checkpoint (update {last_good}) is kept in {run.path / CHECKPOINT}"
                if last_good is not None else "no checkpoint had been written yet")

    try:
        while engine.update_idx < total:
            try:
                row = engine.iterate()
            except NonFiniteError as e:
                raise NonFiniteError(f"{e}; training stopped, {kept()}") from None
            run.log(row)
            if bar is not None:
                ret = row["rollout/episode_return_mean"]
                bar.set_postfix(sps=f"{row['time/sps']:.0f}", ret="n/a" if math.isnan(ret) else f"{ret:.1f}",
                                refresh=False)
                bar.update(cfg.batch_size)
            if engine.update_idx % cfg.checkpoint_every == 0 or engine.update_idx == total:
                try:
                    run.save_checkpoint(checkpoint_payload(cfg, engine))
                except StorageError as e:
                    resume = "; make room, then continue with --resume" if last_good is not None else ""
                    raise StorageError(f"{e}; training stopped, {kept()}{resume}") from e
                last_good = engine.update_idx
            if eval_envs is not None and (engine.update_idx % cfg.eval_every == 0 or engine.update_idx == total):
                run.log_eval({"update": engine.update_idx, "env_steps": engine.env_steps,
                              **periodic_evaluation(engine, eval_envs, cfg.eval_episodes)})
    finally:
        if bar is not None:
            bar.close()
        if eval_envs is not None:
            eval_envs.close()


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


def evaluate(run_dir: str | Path, episodes: int = 10, seed: int = 0, deterministic: bool = True,
             task: str | None = None, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """:func:`evaluate_policy`, then write the result to ``eval.json`` (``eval-<Name>.json`` for another
    ``task``) and append it to ``eval_history.jsonl``."""
    run_dir = Path(run_dir)
    read_config(run_dir)  # a clear error for a directory that holds no run, before the write probe
    name = eval_file(task)
    check_writable(run_dir, name)  # before the episodes, not after them
    result = evaluate_policy(run_dir, episodes, seed, deterministic, task=task, env_kwargs=env_kwargs)
    write_eval(run_dir, result, name)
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
        cfg = dataclasses.replace(cfg, task=task, env_kwargs=dict(env_kwargs or {}))
    torch.set_num_threads(cfg.torch_threads)
    engine, envs = build(cfg, n_envs=1, vector="sync")
    try:
        st = ckpt["engine"]
        if ckpt["observation_space"] != envs.single_observation_space or \
                ckpt["action_space"] != envs.single_action_space:
            raise ConfigError(f"{cfg.task} has other observation or action spaces than the run's task: its policy "
                              "cannot act there (evaluate on a task of the same robot and observations)")
        engine.policy.load_state_dict(st["policy"])
        engine.obs_norm.load_state_dict(st["obs_norm"])
        result = run_episodes(engine, envs, episodes, seed, deterministic)
    finally:
        envs.close()
    return {"task": cfg.task, "method": cfg.method, "episodes": episodes, "seed": seed,
            "deterministic": deterministic, "env_steps_trained": st["counters"]["env_steps"], **result}


def run_episodes(engine: PPO, envs: Any, episodes: int, seed: int, deterministic: bool,
                 max_steps: int | None = None, on_step: Callable[..., None] | None = None) -> dict[str, Any]:
    """``episodes`` episodes of ``engine``'s policy (its mean action when ``deterministic``) on the one-env
    vector env ``envs``, reset with ``seed``, through the engine's observation normalizer (read only).

    ``max_steps`` cuts every episode after that many steps (the next starts from a reset). ``on_step(episode,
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
            if engine.kernels is not None:  # the engine's fast path (hatrl.kernels), as its rollouts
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
            if max_steps is not None and ep_len >= max_steps and not end[0]:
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
