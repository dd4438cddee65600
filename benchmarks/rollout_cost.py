"""What does a rollout cost per env step outside the simulator? The engine's rollout (``PPO.collect``) against
the task's own ``env.step`` measured inside it, for the flat policy and the composite (HAT) at batch 1, at the
standard scale's settings; and the task's step against Gymnasium's Ant-v5 at equal frame skip.

Per policy (the standard scale's committed pretrainings, ``pretrained/ant/flat`` and ``pretrained/ant/hat``: their
configs and trained parameters, so the ant walks and episodes end as in training), one engine is built as
``hatrl train`` builds it (:func:`hatrl.train.build`, one torch thread) and runs ``--rounds`` rollouts of
``n_steps`` (512) after a warm-up. In each, this thread's CPU time (``time.thread_time``: the envs, the policy
and the normalizers all run in it; another process on a shared machine does not count) is split by timers
wrapped around the task's ``step`` (the MuJoCo simulation and the task's Python: rewards, goals, observation),
the vector env's ``step`` (less the task's: the vector env and Gymnasium's wrappers), the policy's inference
(``kernels.act``), the observation normalizer's ``update`` and ``normalize`` and the reward scaler; the rest is
the engine's loop (its buffers, checks and bookkeeping). The figure of merit is rollout / task step. Each timer
costs ~1 us per call, counted in what it wraps.

``--baseline REV`` measures a git revision's code the same way in the same run (a throwaway ``git worktree`` of
REV, workers alternating with this checkout's round by round), so a change is judged by a ratio measured side by
side under the same load, never by absolute times from another day's machine.

``--n-envs 1,8`` measures each policy at batch 1 and with 8 envs per policy call (64 steps of 8 envs: the same
512 env steps, the inference batched by 8, as the cost study's ``env8`` candidates run).

``--ant-v5`` (on by default) also steps the task and Gymnasium's Ant-v5 (``frame_skip`` 5 both) with the same
uniform random actions, alternating blocks of steps, each env reset when its episode ends.

    python benchmarks/rollout_cost.py --baseline 465e2b1          # ~3 min on a loaded 2-core machine
    python benchmarks/rollout_cost.py --rounds 3 --no-write        # a quick look at this checkout
    python benchmarks/rollout_cost.py --n-envs 1,8                 # batch 1 and 8 envs per policy call
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "rollout_cost.md"
FINDINGS = "## Findings"
POLICIES = {"flat": "pretrained/ant/flat", "hat": "pretrained/ant/hat"}
"""Policy -> the committed run whose config and parameters it is measured with."""
BATCH = 512
"""Env steps per rollout (the standard scale's 512 x 1; with --n-envs N, 512 / N steps of N envs)."""


class _Timer:
    """Wraps ``fn``: adds this thread's CPU time spent in it to :attr:`total`."""

    def __init__(self, fn):
        self.fn, self.total, self.calls = fn, 0.0, 0

    def __call__(self, *a, **kw):
        t0 = time.thread_time()
        try:
            return self.fn(*a, **kw)
        finally:
            self.total += time.thread_time() - t0
            self.calls += 1


def measure_rollouts(policy: str, rounds: int, seed: int = 0, n_envs: int = 1) -> list[dict[str, float]]:
    """Per round, microseconds per env step: ``rollout``, ``task_step`` (every env's own step), ``act`` (the
    policy's inference), ``vec`` (the vector env and wrappers), ``normalizers``, ``loop`` (the rest). ``n_envs``
    > 1: that many envs per policy call, the rollout ``512 / n_envs`` steps long (the same 512 env steps)."""
    import dataclasses

    import torch

    from hatrl.runs import load_checkpoint, read_config
    from hatrl.threads import limit_threads
    from hatrl.train import build

    limit_threads(1)
    run = ROOT / POLICIES[policy]
    cfg = read_config(run)
    if n_envs != 1:
        cfg = dataclasses.replace(cfg, n_envs=n_envs, ppo=dataclasses.replace(cfg.ppo, n_steps=BATCH // n_envs))
    engine, envs = build(cfg, full_info=False)
    engine.reset(seed)
    st = load_checkpoint(run)["engine"]
    engine.policy.load_state_dict(st["policy"])
    engine.obs_norm.load_state_dict(st["obs_norm"])
    step_timers = []
    for env in envs.envs:  # every env's own step, summed
        base = env.unwrapped
        step_timers.append(_Timer(base.step))
        base.step = step_timers[-1]
    if engine.kernels is None:
        raise SystemExit(f"{policy}: the engine has no fast path (kernels {cfg.ppo.kernels}); nothing to measure")
    act_timer = _Timer(engine.kernels.act)
    engine.kernels.act = act_timer
    vec_timer = _Timer(envs.step)
    envs.step = vec_timer
    norm = [_Timer(engine.obs_norm.update), _Timer(engine.obs_norm.normalize), _Timer(engine.rew_scaler)]
    engine.obs_norm.update, engine.obs_norm.normalize, engine.rew_scaler = norm
    timers = [*step_timers, act_timer, vec_timer, *norm]
    engine.collect()  # warm-up: caches, the side-by-side weights, first episodes
    out = []
    with torch.no_grad():
        for _ in range(rounds):
            for t in timers:
                t.total = 0.0
            t0 = time.thread_time()
            batch = engine.collect()
            total = time.thread_time() - t0
            n = int(batch.actions.shape[0])
            us = lambda s, n=n: 1e6 * s / n  # noqa: E731
            normalizers = sum(t.total for t in norm)
            task = sum(t.total for t in step_timers)
            out.append({"rollout": us(total), "task_step": us(task), "act": us(act_timer.total),
                        "vec": us(vec_timer.total - task), "normalizers": us(normalizers),
                        "loop": us(total - vec_timer.total - act_timer.total - normalizers)})
    envs.close()
    return out


def measure_ant_v5(blocks: int, steps: int = 500) -> list[dict[str, float]]:
    """Per block, microseconds per step of hatrl's AntContinuousGoal (its standard kwargs) and Ant-v5."""
    import gymnasium as gym
    import numpy as np

    import hatrl.envs  # noqa: F401  (registers the tasks)
    from hatrl.runs import read_config

    cfg = read_config(ROOT / POLICIES["flat"])
    envs = {"task": gym.make(cfg.task, **cfg.env_kwargs).unwrapped, "ant_v5": gym.make("Ant-v5").unwrapped}
    skips = {name: e.frame_skip for name, e in envs.items()}
    if len(set(skips.values())) != 1:
        raise SystemExit(f"frame skips differ: {skips}")
    rng = np.random.default_rng(0)
    for i, e in enumerate(envs.values()):
        e.reset(seed=i)
    out = []
    for b in range(blocks):
        row = {}
        names = list(envs) if b % 2 == 0 else list(envs)[::-1]
        for name in names:
            e = envs[name]
            acts = rng.uniform(-1, 1, (steps, e.action_space.shape[0])).astype(np.float32)
            total = 0.0
            for a in acts:
                t0 = time.thread_time()
                _, _, term, trunc, _ = e.step(a)
                total += time.thread_time() - t0
                if term or trunc:
                    e.reset()
            row[name] = 1e6 * total / steps
        out.append(row)
    return out


def row_name(policy: str, n_envs: int) -> str:
    return policy if n_envs == 1 else f"{policy}, {n_envs} envs"


def worker(rollouts: int, n_envs: list[int]) -> None:
    """This process's checkout: one JSON line of every measurement (per policy and number of envs)."""
    res = {row_name(p, n): measure_rollouts(p, rollouts, n_envs=n) for p in POLICIES for n in n_envs}
    print("RESULT " + json.dumps(res), flush=True)


def run_worker(script: str, src: Path, args: list[str]) -> dict:
    """Run ``script --worker ARGS`` on the checkout whose package is under ``src`` (one thread for torch and BLAS)
    and return the JSON of its last ``RESULT`` line."""
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, script, "--worker", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True)
    if proc.returncode != 0:
        raise SystemExit(f"worker at {src} failed:\n{proc.stderr[-3000:]}")
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def write_keeping_findings(path: Path, text: str) -> None:
    """Write a results page, keeping what it holds from its :data:`FINDINGS` heading on (written by hand)."""
    if path.exists() and FINDINGS in path.read_text():
        text += "\n" + FINDINGS + path.read_text().split(FINDINGS, 1)[1]
    path.write_text(text)
    print(f"wrote {path}")


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()


@contextmanager
def checkouts(baseline: str | None, error: Callable[[str], Any]) -> Iterator[dict[str, Path]]:
    """``{name: src}`` of this checkout and, with ``baseline`` (a git revision), of a throwaway worktree of it,
    removed afterwards; ``error`` (``ArgumentParser.error``) gets a revision that is none."""
    head = git("rev-parse", "--short", "HEAD") + ("+changes" if git("status", "--porcelain", "--", "src") else "")
    out = {f"this checkout ({head})": ROOT / "src"}
    if not baseline:
        yield out
        return
    try:
        rev = git("rev-parse", "--short", baseline)
    except subprocess.CalledProcessError:
        error(f"--baseline {baseline!r} is not a git revision of this repository")
        raise
    tmp = Path(tempfile.mkdtemp(prefix="benchmark-baseline-"))
    git("worktree", "add", "--detach", str(tmp / "wt"), rev)
    try:
        yield {f"baseline ({rev})": tmp / "wt" / "src", **out}
    finally:
        git("worktree", "remove", "--force", str(tmp / "wt"))


def _med(xs: list[float]) -> str:
    return f"{statistics.median(xs):.0f} ({min(xs):.0f}-{max(xs):.0f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=4, help="alternations (each: one worker per checkout)")
    ap.add_argument("--per-worker", type=int, default=2, help="rollouts of 512 steps per policy per worker")
    ap.add_argument("--baseline", metavar="REV", help="a git revision to measure side by side (a worktree)")
    ap.add_argument("--no-ant-v5", action="store_true", help="skip the task against Ant-v5")
    ap.add_argument("--n-envs", default="1", help="comma-separated numbers of envs per policy call, each a "
                    "divisor of 512 (e.g. 1,8: batch 1 and the 8-env rollout of the cost study's candidates)")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    try:
        n_envs = list(dict.fromkeys(int(n) for n in args.n_envs.split(",") if n.strip()))
    except ValueError:
        n_envs = []
    if not n_envs or any(n < 1 or BATCH % n for n in n_envs):
        ap.error(f"--n-envs {args.n_envs!r}: give comma-separated divisors of {BATCH}, e.g. 1,8")
    if args.worker:
        worker(args.per_worker, n_envs)
        return
    if args.rounds < 1 or args.per_worker < 1:
        ap.error("--rounds and --per-worker must be >= 1")
    rows = [row_name(p, n) for p in POLICIES for n in n_envs]
    load0 = os.getloadavg()[0]
    with checkouts(args.baseline, ap.error) as srcs:
        per: dict[str, dict[str, list[dict]]] = {name: {p: [] for p in rows} for name in srcs}
        for r in range(args.rounds):
            for name in (list(srcs) if r % 2 == 0 else list(srcs)[::-1]):
                res = run_worker(__file__, srcs[name], ["--per-worker", str(args.per_worker), "--n-envs",
                                                        ",".join(map(str, n_envs))])
                for p in rows:
                    per[name][p] += res[p]
                print(f"round {r + 1}/{args.rounds} {name}: " + ", ".join(
                    f"{p} {statistics.median(x['rollout'] / x['task_step'] for x in res[p]):.2f}x" for p in rows),
                    flush=True)
    ant = [] if args.no_ant_v5 else measure_ant_v5(blocks=8)
    text = _report(args, per, ant, load0)
    print(text)
    if args.no_write:
        return
    write_keeping_findings(RESULTS, text)


def _report(args, per, ant, load0) -> str:
    import mujoco
    import numpy as np
    import torch

    from hatrl.runs import cpu_name

    lines = [
        "# Rollout cost per env step: the engine's rollout against the task's own step", "",
        f"`python benchmarks/rollout_cost.py {' '.join(sys.argv[1:])}`".replace(" `", "`"), "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores, shared (load average {load0:.1f} at the start); Python "
        f"{platform.python_version()}, torch {torch.__version__} (1 thread), numpy {np.__version__}, mujoco "
        f"{mujoco.__version__}. CPU time of the measuring thread (`time.thread_time`), microseconds per env step, "
        f"median (min-max) over {args.rounds} x {args.per_worker} rollouts of 512 env steps (N envs: 512 / N "
        "steps each) per checkout; the "
        "checkouts' workers alternated round by round.", "",
        "| checkout | policy | rollout | task's step | policy inference | vector env and wrappers | normalizers "
        "| the engine's loop | rollout / task's step |",
        "|---|---|---|---|---|---|---|---|---|"]
    for name, pols in per.items():
        for p, rows in pols.items():
            ratio = [x["rollout"] / x["task_step"] for x in rows]
            lines.append(f"| {name} | {p} | {_med([x['rollout'] for x in rows])} | "
                         f"{_med([x['task_step'] for x in rows])} | {_med([x['act'] for x in rows])} | "
                         f"{_med([x['vec'] for x in rows])} | {_med([x['normalizers'] for x in rows])} | "
                         f"{_med([x['loop'] for x in rows])} | **{statistics.median(ratio):.2f}** "
                         f"({min(ratio):.2f}-{max(ratio):.2f}) |")
    if len(per) == 2:
        (base, b), (new, n) = per.items()
        lines += ["", f"Rollout time, {new} / {base}, per policy (medians): " + ", ".join(
            f"{p} {statistics.median(x['rollout'] for x in n[p]) / statistics.median(x['rollout'] for x in b[p]):.2f}"
            for p in n) + "."]
    if ant:
        task = [x["task"] for x in ant]
        v5 = [x["ant_v5"] for x in ant]
        ratio = [x["task"] / x["ant_v5"] for x in ant]
        lines += ["", "The task's step against Gymnasium's Ant-v5 (frame skip 5 both, uniform random actions, "
                  f"{len(ant)} alternating blocks of 500 steps): AntContinuousGoal {_med(task)} us, Ant-v5 "
                  f"{_med(v5)} us, ratio **{statistics.median(ratio):.2f}** ({min(ratio):.2f}-{max(ratio):.2f})."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
