"""Training cost per env step of the composite policy (k = 8) against the flat Gaussian policy, through the engine.

Builds one engine per policy with :func:`hatrl.train.build` (same task, same PPO settings: ``n_steps`` 2048,
10 epochs, minibatch 64, one env, one torch thread), then alternates them in one process: one PPO update each
(rollout of ``n_steps`` env steps, then the update's epochs of minibatch steps), in a rotating order, ``rounds``
times after a warm-up update. Cost per env step = (rollout + update) / ``n_steps``, in this thread's CPU time
(``time.thread_time``: the env, the policy and the optimizer all run in this thread, and other processes on a
shared machine do not count). The ratio to the Gaussian is taken per round (the two ran back to back, under the
same load) and the median over rounds is reported, with its min-max.

Policies:

* ``gaussian``: ``--method gaussian`` (64x64 tanh mean and critic, state-independent log-std);
* ``hat``: ``--method hat`` (alpha = beta = 0.01: DR and UR in every minibatch's loss), default sizes;
* ``mcp``: ``--method mcp`` (alpha = beta = 0: DR and UR only as metrics), default sizes;
* ``hat-mcp-size`` / ``mcp-mcp-size``: the same with MCP's sizes (:data:`hatrl.policies.mcp.MCP_SIZES`).

    python benchmarks/hat_cost.py                 # ~10 min on a loaded 2-core machine
    python benchmarks/hat_cost.py --rounds 2 --n-steps 512 --no-write   # quick look while developing
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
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
from hatrl.config import PPOConfig, TrainConfig
from hatrl.policies.mcp import DEFAULT_SIZES, MCP_SIZES
from hatrl.train import build

RESULTS = Path(__file__).resolve().parent / "results" / "hat_cost.md"
FINDINGS = "## Findings"
TASK = "hatrl/AntContinuousGoal-v0"
POLICIES = {
    "gaussian": ("gaussian", {}),
    "hat": ("hat", {}),
    "mcp": ("mcp", {}),
    "hat-mcp-size": ("hat", dict(MCP_SIZES)),
    "mcp-mcp-size": ("mcp", dict(MCP_SIZES)),
}


def make_engine(name: str, n_steps: int, seed: int):
    method, policy_kwargs = POLICIES[name]
    cfg = TrainConfig(task=TASK, method=method, policy_kwargs=policy_kwargs, seed=seed, total_steps=10 * n_steps,
                      ppo=PPOConfig(n_steps=n_steps))
    engine, envs = build(cfg, full_info=False)  # as `hatrl train`
    engine.reset(seed)
    return engine, envs


def one_update(engine) -> tuple[float, float]:
    """(rollout, update) thread CPU seconds of one PPO update."""
    t0 = time.thread_time()
    batch = engine.collect()
    t1 = time.thread_time()
    engine.update(batch)
    engine.update_idx += 1
    return t1 - t0, time.thread_time() - t1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--n-steps", type=int, default=2048)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--extra", nargs="*", default=[], metavar="NAME=METHOD:JSON",
                    help="more policies to time, e.g. hat-64='hat:{\"primitive_trunk\": [64]}'")
    args = ap.parse_args()
    for spec in args.extra:
        name, rest = spec.split("=", 1)
        method, kw = rest.split(":", 1)
        POLICIES[name] = (method, json.loads(kw))
        args.policies.append(name)
    if "gaussian" not in args.policies:
        args.policies.insert(0, "gaussian")
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    engines = {n: make_engine(n, args.n_steps, args.seed) for n in args.policies}
    for e, _ in engines.values():  # warm-up update (allocator, first-call paths), not timed
        one_update(e)
    costs: dict[str, list[tuple[float, float]]] = {n: [] for n in engines}
    names = list(engines)
    t_start = time.perf_counter()
    for r in range(args.rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for n in order:
            costs[n].append(one_update(engines[n][0]))
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(
            f"{n} {1e6 * sum(costs[n][-1]) / args.n_steps:.0f} us/step" for n in names), flush=True)
    wall = time.perf_counter() - t_start
    for _, envs in engines.values():
        envs.close()

    per = {n: [(ro + up) / args.n_steps for ro, up in c] for n, c in costs.items()}
    rows = []
    for n in names:
        ratios = [a / b for a, b in zip(per[n], per["gaussian"], strict=True)]
        ro = statistics.median(c[0] for c in costs[n]) / args.n_steps
        up = statistics.median(c[1] for c in costs[n]) / args.n_steps
        rows.append((n, statistics.median(per[n]), ro, up, statistics.median(ratios), min(ratios), max(ratios)))
    header = ("| policy | method | sizes | cost per env step (µs) | rollout (µs) | update (µs) | ratio to gaussian "
              "(median) | ratio min-max |\n|---|---|---|---|---|---|---|---|")
    lines = [header]
    for n, tot, ro, up, med, lo, hi in rows:
        sizes = ("64x64" if n == "gaussian" else "MCP" if n.endswith("mcp-size") else "default" if n in ("hat", "mcp")
                 else "below")
        lines.append(f"| {n} | {POLICIES[n][0]} | {sizes} | {1e6 * tot:.0f} | {1e6 * ro:.0f} | {1e6 * up:.0f} | "
                     f"**{med:.2f}x** | {lo:.2f}-{hi:.2f} |")
    table = "\n".join(lines)
    print(table)
    if args.no_write:
        return
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    ppo = PPOConfig(n_steps=args.n_steps)
    extra = "".join(f"\n`{n}`: `--method {POLICIES[n][0]}`, sizes {_sizes(POLICIES[n][1])}." for n in names
                    if n not in ("gaussian", "hat", "mcp", "hat-mcp-size", "mcp-mcp-size"))
    text = f"""# HAT/MCP composite policy: training cost per env step against the flat Gaussian policy

Machine: {cpu}, {os.cpu_count()} cores, shared (load average {load0:.1f} at the start); Python
{platform.python_version()}, torch {torch.__version__} (1 thread), numpy {np.__version__}, mujoco {mujoco.__version__},
gymnasium {gymnasium.__version__}, hatrl {hatrl.__version__}; {dt.date.today().isoformat()}; {wall:.0f} s wall.

`{" ".join(["python", "benchmarks/hat_cost.py", *(shlex.quote(x) for x in sys.argv[1:])])}`: task `{TASK}`, one env, PPO
n_steps {ppo.n_steps}, {ppo.n_epochs} epochs, minibatch {ppo.minibatch_size} (the defaults), the same for every
policy; one warm-up update each, then {args.rounds} rounds of one update per policy, alternated in a rotating order
in one process. Cost = (rollout + update) thread CPU time / env steps of the update (env simulation, policy,
normalizers, GAE, optimizer: everything a training step costs); the ratio is per round against that round's
Gaussian update, median and min-max over rounds. Target: composite (k = 8) at most 1.4x the Gaussian.

Default sizes (`MCPPolicy()`, `preset="default"`): {_sizes(DEFAULT_SIZES)}. MCP sizes (`preset="mcp"`):
{_sizes(MCP_SIZES)}. Critic 64x64 tanh in both (the Gaussian's).{extra}

{table}
"""
    if RESULTS.exists() and FINDINGS in RESULTS.read_text():  # hand-written findings survive a rerun
        text += "\n" + FINDINGS + RESULTS.read_text().split(FINDINGS, 1)[1]
    RESULTS.write_text(text)
    print(f"wrote {RESULTS}")


def _sizes(sizes: dict) -> str:
    return ", ".join(f"{k} {list(v)}" for k, v in sizes.items())


if __name__ == "__main__":
    main()
