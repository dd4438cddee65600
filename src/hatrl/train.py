"""Run a training job end to end: run directory, envs, policy, engine, checkpoints, periodic evaluations.

A transfer (``cfg.init_from``) is set up by :mod:`hatrl.transfer`; evaluating a finished run is
:mod:`hatrl.evaluation`.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from hatrl.agent import make_policy
from hatrl.algos.ppo import PPO
from hatrl.config import TrainConfig
from hatrl.errors import ConfigError, NonFiniteError, StorageError
from hatrl.evaluation import periodic_evaluation
from hatrl.lock import run_lock
from hatrl.methods import get_method
from hatrl.pack import refuse_packed
from hatrl.runs import CHECKPOINT, RunDir, discard_unstarted, load_checkpoint, read_config, refuse_results_only
from hatrl.threads import limit_threads
from hatrl.transfer import check_transfer_source, init_transfer, transfer_config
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
        policy = make_policy(cfg, envs.single_observation_space, envs.single_action_space)
        try:
            schedule = method.schedule(method_kwargs, transfer)
        except ValueError as e:
            raise ConfigError(f"bad --method-kwargs for {cfg.method!r}: {e}") from e
        engine = PPO(cfg.ppo, policy, envs, schedule, num_updates=cfg.num_updates)
    except Exception:
        envs.close()
        raise
    return engine, envs


def checkpoint_payload(cfg: TrainConfig, engine: PPO) -> dict[str, Any]:
    from hatrl import __version__

    envs = engine.envs
    return {"engine": engine.state_dict(), "config": cfg.to_dict(), "hatrl_version": __version__,
            "observation_space": envs.single_observation_space, "action_space": envs.single_action_space}


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True) -> Path:
    """Train ``cfg`` into run directory ``out`` (or continue it with ``resume``). Returns the run path.

    ``out`` is locked for the whole run (:func:`hatrl.lock.run_lock`): a second process training into it is
    refused before it reads or writes anything. A transfer (``cfg.init_from``) without ``policy_kwargs`` builds
    its policy with the source run's (:func:`hatrl.transfer.transfer_config`), and the resolved config is what
    the run directory records."""
    with run_lock(out):
        return _train(cfg, Path(out), resume, progress)


def _train(cfg: TrainConfig, out: Path, resume: bool, progress: bool) -> Path:
    cfg = transfer_config(cfg)
    run: RunDir | None = None
    if resume:
        refuse_results_only(out)  # an exported run: complete progress, no checkpoint; never discarded
    if resume and discard_unstarted(out):  # killed before its first checkpoint: nothing to continue, start over
        resume = False
    method = get_method(cfg.method, transfer=cfg.init_from is not None)
    if resume:
        if (out / CHECKPOINT).exists():  # before anything is written: a packed run has nothing to resume with
            refuse_packed(load_checkpoint(out), out)
        # the kwargs given over the run's recorded ones: only a kwarg given differently is a difference
        cfg = replace(cfg, method_kwargs={**read_config(out).method_kwargs, **cfg.method_kwargs})
        run = RunDir.open_resume(out, cfg)
    else:
        # every kwarg resolved, so that config.json records them all: a later change of a default does not
        # change this run when it is resumed, extended or evaluated
        _check_given_period(cfg)
        cfg = replace(cfg, method_kwargs=method.resolve_kwargs(cfg.method_kwargs, cfg.init_from is not None))
        RunDir.check_creatable(out)
        if cfg.init_from is not None:
            if Path(cfg.init_from).resolve() == out.resolve():
                raise ConfigError("--from and --out are the same directory; transfer into a new --out")
            check_transfer_source(cfg)  # fail before building anything when the source is unusable
    limit_threads(cfg.torch_threads)
    engine, envs = build(cfg, full_info=False)  # validates the task, method and kwargs before anything is written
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
        discard_unstarted(out)  # and run_lock removes the directory if it made it
        raise
    finally:
        if run is not None:
            run.close()
        envs.close()
    return out


def _check_given_period(cfg: TrainConfig) -> None:
    """A HAT transfer's ``period`` (given, not the default) must leave room for a primitives phase: with P >= the
    run's updates (``period_unit`` "step": its minibatch gradient steps) every one trains the gating, which
    silently turns HAT into MCP."""
    p = cfg.method_kwargs.get("period")
    if cfg.init_from is None or not isinstance(p, int) or isinstance(p, bool):
        return
    n = cfg.num_updates
    if cfg.method_kwargs.get("period_unit") == "step":
        per = cfg.ppo.n_epochs * math.ceil(cfg.batch_size / cfg.ppo.minibatch_size)  # as the engine steps
        if p >= n * per > 0:
            raise ConfigError(f"--period {p} (gradient steps) is not shorter than the run: its {n * per} gradient "
                              f"steps ({n} updates of {per}) would all train the gating and none the primitives; "
                              f"give --period below {n * per}, or more --steps")
    elif p >= n > 0:
        raise ConfigError(f"--period {p} is not shorter than the run: its {n} updates (--steps {cfg.total_steps} "
                          f"at {cfg.batch_size} env steps per update) would all train the gating and none the "
                          f"primitives; give --period below {n}, or more --steps")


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
                ret, skill = row["rollout/episode_return_mean"], row.get("rollout/episode_skill_mean")
                shown = {engine.skill_key: f"{skill:.1f}"} if skill is not None and not math.isnan(skill) else {}
                bar.set_postfix(sps=f"{row['time/sps']:.0f}", ret="n/a" if math.isnan(ret) else f"{ret:.1f}",
                                **shown, refresh=False)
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
