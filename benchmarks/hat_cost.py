"""Training cost per env step of the composite policy (HAT, k = 8) and the flat Gaussian policy, on each fast path,
side by side with today's path, through the engine.

Builds one engine per (setting, policy, path) with :func:`hatrl.train.build` (as ``hatrl train``, one torch
thread), then alternates them in one process: one PPO update each (rollout, then the update's epochs of minibatch
steps), in a rotating order, ``rounds`` times after a warm-up update. Cost per env step = (rollout + update) /
env steps, in this thread's CPU time (``time.thread_time``: the envs, the policy and the optimizer all run in this
thread, and other processes on a shared machine do not count). The speed-up of a path is taken per round against
the same policy's ``today`` path in the same setting (the two ran back to back, under the same load), and the
median over rounds is reported, with its min-max.

Settings:

* ``defaults``: the engine's PPO defaults (``n_steps`` 2048, 10 epochs, minibatch 64), the policies' default sizes
  (flat 64x64 tanh; composite: 256-256 trunk, 256-256 gating, 64x64 tanh critic, state-dependent stds);
* ``calibrated``: rl-baselines3-zoo's Ant PPO (``n_steps`` 512, minibatch 32, 10 epochs, ...), the ant task with
  the PyBullet costs and progress x3, flat 256x256 ReLU; the composite with parameter stds and a 256x256 ReLU
  critic (:data:`SETTINGS`): the settings of the reproduction.

Policies: ``gaussian`` (``--method gaussian``), ``hat`` (HAT pretraining: DR and UR in every minibatch's loss) and
``hat-transfer`` (HAT's transfer: alpha = beta = 0, the alternation of gating-only and primitives-only updates,
here with period 1 so the rounds alternate between the two phases).

Paths (:data:`PATHS`): ``today`` (``--kernels numpy-flat``, one env: hatrl 0.1's path, bit-identical),
``closed-form`` (``--kernels numpy``: the composite's closed-form gradient), ``8-envs`` (8 envs of
``n_steps / 8`` steps, the same batch: one policy call per 8 env steps), both, and both with twice the minibatch.

    python benchmarks/hat_cost.py                         # ~5 min on a loaded 2-core machine
    python benchmarks/hat_cost.py --rounds 2 --settings calibrated --no-write   # a quick look
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import gymnasium
import mujoco
import numpy as np
import torch

import hatrl
from hatrl.algos.schedules import Alternating
from hatrl.config import PPOConfig, TrainConfig
from hatrl.threads import limit_threads
from hatrl.train import build

RESULTS = Path(__file__).resolve().parent / "results" / "hat_cost.md"
FINDINGS = "## Findings"
TASK = "hatrl/AntContinuousGoal-v0"
_ZOO_PPO = {"n_steps": 512, "minibatch_size": 32, "lr": 2e-5, "gamma": 0.98, "gae_lambda": 0.8, "clip_coef": 0.1,
            "max_grad_norm": 0.6, "vf_coef": 0.677}
SETTINGS: dict[str, dict] = {
    "defaults": {"ppo": {}, "env_kwargs": {}, "gaussian": {}, "hat": {}},
    "calibrated": {"ppo": _ZOO_PPO,
                   "env_kwargs": {"ctrl_cost_weight": 0.05, "healthy_z_range": [0.2, 10.0],
                                  "progress_reward_weight": 3.0},
                   "gaussian": {"hidden": [256, 256], "activation": "relu", "log_std_init": -2.0},
                   "hat": {"log_std_init": -1.307, "state_dependent_std": False, "critic_hidden": [256, 256],
                           "critic_activation": "relu"}},
}
"""Per setting: PPO flags, the task's keywords and each policy family's ``--policy-kwargs``."""
PATHS: dict[str, tuple[str, int, int]] = {
    "today": ("numpy-flat", 1, 1), "closed-form": ("numpy", 1, 1), "8-envs": ("numpy-flat", 8, 1),
    "closed-form+8-envs": ("numpy", 8, 1), "closed-form+8-envs+2x-minibatch": ("numpy", 8, 2)}
"""Path -> (``--kernels``, ``--n-envs``, minibatch factor); the rollout per env is ``n_steps / n_envs`` long (the
same batch). The last changes the learning algorithm (half as many gradient steps): only where a learning check
says it learns no worse."""
FLAT_SAME = {"closed-form": "today", "closed-form+8-envs": "8-envs"}
"""The flat policy's gradient is closed-form on every path: these paths are the same as their value for it."""
POLICIES = ("gaussian", "hat", "hat-transfer")


def batch_size(setting: str, override: int | None) -> int:
    """Env steps per update: the setting's ``n_steps`` (one env), or ``override``."""
    return override or SETTINGS[setting]["ppo"].get("n_steps", PPOConfig().n_steps)


def make_engine(setting: str, policy: str, path: str, seed: int, batch: int | None = None):
    s = SETTINGS[setting]
    kernels, n_envs, mb_factor = PATHS[path]
    ppo = {**s["ppo"], "kernels": kernels}
    ppo["n_steps"] = batch_size(setting, batch) // n_envs
    ppo["minibatch_size"] = ppo.get("minibatch_size", PPOConfig().minibatch_size) * mb_factor
    method = "gaussian" if policy == "gaussian" else "hat"
    method_kwargs = {"alpha": 0.0, "beta": 0.0} if policy == "hat-transfer" else {}
    cfg = TrainConfig(task=TASK, method=method, env_kwargs=s["env_kwargs"], policy_kwargs=s[method],
                      method_kwargs=method_kwargs, seed=seed, n_envs=n_envs, total_steps=100 * ppo["n_steps"] * n_envs,
                      ppo=PPOConfig(**ppo))
    engine, envs = build(cfg, full_info=False)  # as `hatrl train`
    if policy == "hat-transfer":  # HAT's transfer schedule (methods/hat.py), alternating every update
        engine.schedule = Alternating(period=1, phases=(("gating", "critic"), ("primitives", "critic")),
                                      names=("gating", "primitives"))
    engine.reset(seed)
    return engine, envs


def one_update(engine) -> tuple[float, float, int]:
    """(rollout, update) thread CPU seconds of one PPO update, and its env steps."""
    t0 = time.thread_time()
    batch = engine.collect()
    t1 = time.thread_time()
    engine.update(batch)
    engine.update_idx += 1
    return t1 - t0, time.thread_time() - t1, batch.size


def _cpu() -> str:
    from hatrl.runs import cpu_name

    return cpu_name()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    ap.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS))
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=None,
                    help="env steps per update instead of each setting's n_steps (the cost per env step does not "
                         "depend on it: the update's minibatch steps and the rollout grow with it alike)")
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args()
    paths = ["today"] + [p for p in args.paths if p != "today"]
    # one thread for torch and for numpy's BLAS, as every run has (hatrl.threads): this thread's CPU time is the
    # measure, and a BLAS helper thread's share of the numpy GEMMs would not be counted in it
    limit_threads(1)
    load0 = os.getloadavg()[0]
    keys = [(s, pol, path) for s in args.settings for pol in args.policies for path in paths
            if not (pol == "gaussian" and path in FLAT_SAME)]
    engines = {key: make_engine(*key, args.seed, args.batch) for key in keys}
    for e, _ in engines.values():  # warm-up update (allocator, first-call paths), not timed
        one_update(e)
    costs: dict[tuple, list[tuple[float, float, int]]] = {key: [] for key in keys}
    t_start = time.perf_counter()
    for r in range(args.rounds):
        order = keys[r % len(keys):] + keys[:r % len(keys)]
        for key in order:
            costs[key].append(one_update(engines[key][0]))
        print(f"round {r + 1}/{args.rounds} done ({time.perf_counter() - t_start:.0f} s)", flush=True)
    wall = time.perf_counter() - t_start
    for _, envs in engines.values():
        envs.close()

    per = {key: [(ro + up) / n for ro, up, n in c] for key, c in costs.items()}
    tables = []
    for s in args.settings:
        lines = [f"### {s}\n",
                 "| policy | path | kernels | envs x steps | minibatch | µs per env step | rollout (µs) | "
                 "update (µs) | speed-up vs today (median) | min-max |", "|---|---|---|---|---|---|---|---|---|---|"]
        for pol in args.policies:
            for path in paths:
                key = (s, pol, path)
                if key not in costs:
                    continue
                base = per[(s, pol, "today")]
                ratios = [b / c for b, c in zip(base, per[key], strict=True)]
                ro = statistics.median(c[0] / c[2] for c in costs[key])
                up = statistics.median(c[1] / c[2] for c in costs[key])
                kernels, n_envs, mb_factor = PATHS[path]
                steps = batch_size(s, args.batch) // n_envs
                mb = SETTINGS[s]["ppo"].get("minibatch_size", PPOConfig().minibatch_size) * mb_factor
                total = statistics.median(per[key])
                lines.append(f"| {pol} | {path} | {kernels} | {n_envs} x {steps} | {mb} | {1e6 * total:.0f} | "
                             f"{1e6 * ro:.0f} | {1e6 * up:.0f} | **{statistics.median(ratios):.2f}x** | "
                             f"{min(ratios):.2f}-{max(ratios):.2f} |")
        tables.append("\n".join(lines))
    table = "\n\n".join(tables)
    print(table)
    if args.no_write:
        return
    settings = "\n".join(f"- `{s}`: PPO {SETTINGS[s]['ppo'] or 'defaults'}; "
                         f"task {SETTINGS[s]['env_kwargs'] or 'defaults'}; "
                         f"flat {SETTINGS[s]['gaussian'] or 'defaults'}; composite {SETTINGS[s]['hat'] or 'defaults'}"
                         for s in args.settings)
    text = f"""# HAT composite policy: training cost per env step on each fast path, against today's

Machine: {_cpu()}, {os.cpu_count()} cores, shared (load average {load0:.1f} at the start); Python
{platform.python_version()}, torch {torch.__version__} (1 thread), numpy {np.__version__}, mujoco {mujoco.__version__},
gymnasium {gymnasium.__version__}, hatrl {hatrl.__version__}; {dt.date.today().isoformat()}; {wall:.0f} s wall.

`{" ".join(["python", "benchmarks/hat_cost.py", *(shlex.quote(x) for x in sys.argv[1:])])}`: task `{TASK}`; one
warm-up update per engine, then {args.rounds} rounds of one update per engine, alternated in a rotating order in one
process. Cost = (rollout + update) thread CPU time / env steps of the update (env simulation, policy, normalizers,
GAE, optimizer: everything a training step costs); the speed-up is per round against the same policy's `today`
path in the same setting, median and min-max over rounds. Paths: `today` = `--kernels numpy-flat`, one env
(hatrl 0.1's path, bit-identical); `closed-form` = `--kernels numpy`; `8-envs` = `--n-envs 8` with `n_steps / 8`
(the same batch per update); `2x-minibatch`: twice the minibatch (half the gradient steps; a change of the
algorithm, pending its learning check). `hat-transfer`: alpha = beta = 0 and HAT's gating/primitives
alternation (period 1 here, so half the rounds train each).

{settings}

{table}
"""
    if RESULTS.exists() and FINDINGS in RESULTS.read_text():  # hand-written findings survive a rerun
        text += "\n" + FINDINGS + RESULTS.read_text().split(FINDINGS, 1)[1]
    RESULTS.write_text(text)
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
