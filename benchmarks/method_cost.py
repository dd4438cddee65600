"""Training cost per env step of every pretraining method at the standard scale, against the flat policy's,
measured side by side in one run.

Per method (``gaussian`` = the flat policy of Scratch and Finetune, ``hat``, ``mcp``, ``option-critic``, ``mlsh``),
one engine is built as ``hatrl train --scale standard`` builds it (:func:`hatrl.train.build` over
:func:`hatrl.presets.resolve`: the standard preset's PPO, networks and method kwargs; one torch and BLAS thread)
on the ant's source task, and the engines alternate in one process: one PPO update each (rollout, then the
update's epochs of minibatch steps), in a rotating order, ``--rounds`` times after a warm-up update. Cost per env
step = (rollout + update) in this thread's CPU time (``time.thread_time``: the envs, the policy and the optimizer
all run in it; another process on a shared machine does not count) / env steps. The figure of merit is each
method's cost over the flat policy's, taken per round (the two ran back to back, under the same load) and
reported as the median over rounds with its min-max.

MLSH's pretraining alternates two phases (per task sample: ``warmup_updates`` with the sub-policies frozen, then
``joint_updates`` training everything; 80 and 120 at the standard scale): each is measured (the update index is
set to land in it) and ``mlsh (run)`` weighs them as a run does.

``--baseline REV`` measures a git revision's code the same way in the same run (a throwaway ``git worktree``,
workers alternating with this checkout's round by round), so a change is judged by a ratio measured side by side.

    python benchmarks/method_cost.py --baseline HEAD~3     # ~4 min on a loaded 2-core machine
    python benchmarks/method_cost.py --rounds 2 --no-write  # a quick look at this checkout
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # run as a script, benchmarks/ is on the path already; imported by a test, not
    sys.path.insert(0, str(HERE))
import cost_study  # noqa: E402  (its candidates' settings)
from rollout_cost import checkouts, run_worker, write_keeping_findings  # noqa: E402  (side-by-side checkouts)

ROOT = HERE.parent
RESULTS = ROOT / "benchmarks" / "results" / "method_cost.md"
TASK = "hatrl/AntContinuousGoal-v0"
SCALE = "standard-v1"  # the settings every method was measured at before --settings env8 (standard-v2's)
METHODS = ("gaussian", "hat", "mcp", "option-critic", "mlsh")
FLAT = "gaussian"
MLSH_PHASES = ("warmup", "joint")
TARGET = 2.0
"""Issue 39's target for the hierarchical baselines: at most 2x the flat policy's cost per env step."""


def _mlsh_updates() -> tuple[int, int]:
    from hatrl.presets import resolve

    kw = resolve(SCALE, TASK, "mlsh")["method_kwargs"]
    return int(kw.get("warmup_updates", 20)), int(kw.get("joint_updates", 30))


SETTINGS = {"env8": cost_study.ALL_LEVERS}
"""``--settings``: rows of every method at other PPO settings over the standard preset's, named ``<row> @<name>``:
``env8`` is the cost study's ``env8-mb128-e5`` levers (8 envs x 64 steps, minibatch 128, 5 epochs: the same 512 env
steps per update; its learning rate changes no cost), ``benchmarks/results/cost_study.md``. Each row's ratio is to
the flat policy at the same settings, in the same round."""

VARIANTS = {"option-critic/term64x64": {"termination_hidden": [64, 64]}}
"""``--variants``: rows of a method with policy kwargs over the standard preset's (a design not adopted, measured
for what it would cost): Option-Critic with DeepRL's 64x64 termination networks."""


def rows(variants: bool = False, settings: tuple[str, ...] = ()) -> list[str]:
    """The measured rows: a method, ``mlsh/<phase>``, with ``variants`` a :data:`VARIANTS` key, and each of those
    but the variants at each of ``settings`` (:data:`SETTINGS`) as ``<row> @<settings>``."""
    out = [m for m in METHODS if m != "mlsh"] + [f"mlsh/{p}" for p in MLSH_PHASES]
    return out + (list(VARIANTS) if variants else []) + [f"{r} @{st}" for st in settings for r in out]


def split_row(row: str) -> tuple[str, str | None]:
    """``"mlsh/joint @env8"`` -> ``("mlsh/joint", "env8")``; a row at the standard settings -> ``(row, None)``."""
    name, _, st = row.partition(" @")
    return name, st or None


def make_engine(method: str, seed: int, policy_kwargs: dict | None = None, settings: str | None = None):
    from hatrl.config import PPOConfig, TrainConfig
    from hatrl.presets import resolve
    from hatrl.train import build

    r = resolve(SCALE, TASK, method)
    over = SETTINGS[settings] if settings is not None else {}
    ppo = PPOConfig(**{**r["ppo"], **over.get("ppo", {})})
    n_envs = int(over.get("train", {}).get("n_envs", r["n_envs"]))
    cfg = TrainConfig(task=TASK, method=method, env_kwargs=r["env_kwargs"],
                      policy_kwargs={**r["policy_kwargs"], **(policy_kwargs or {})},
                      method_kwargs=r["method_kwargs"], seed=seed, n_envs=n_envs,
                      total_steps=1000 * ppo.n_steps * n_envs, ppo=ppo)
    engine, envs = build(cfg, full_info=False)
    engine.reset(seed)
    return engine, envs


def one_update(engine, update_idx: int | None = None) -> tuple[float, float, int]:
    """(rollout, update) thread CPU seconds of one PPO update, and its env steps; ``update_idx`` places the
    update in the schedule (MLSH's phases)."""
    if update_idx is not None:
        engine.update_idx = update_idx
    t0 = time.thread_time()
    batch = engine.collect()
    t1 = time.thread_time()
    engine.update(batch)
    t2 = time.thread_time()
    engine.update_idx += 1
    return t1 - t0, t2 - t1, batch.size


def worker(rounds: int, seed: int, variants: bool = False, settings: tuple[str, ...] = ()) -> None:
    """This process's checkout: every row's per-round (rollout, update) µs per env step, one JSON line."""
    from hatrl.threads import limit_threads

    limit_threads(1)
    warmup, _ = _mlsh_updates()
    engines = {}
    for row in rows(variants, settings):
        name, st = split_row(row)
        engines[row] = make_engine(name.split("/")[0], seed, VARIANTS.get(name), st)
    # MLSH's phases: one engine each, its update index kept inside the first block's phase (no master reset)
    phase = {"mlsh/warmup": lambda i: 1 + i % max(warmup - 1, 1), "mlsh/joint": lambda i: warmup + 1 + i}
    where = {row: phase[split_row(row)[0]] for row in engines if split_row(row)[0] in phase}
    for row, (e, _) in engines.items():  # warm-up update (allocator, first-call paths), not timed
        one_update(e, where[row](0) if row in where else None)
    out: dict[str, list[list[float]]] = {row: [] for row in engines}
    keys = list(engines)
    for r in range(rounds):
        for row in keys[r % len(keys):] + keys[:r % len(keys)]:
            ro, up, n = one_update(engines[row][0], where[row](r + 1) if row in where else None)
            out[row].append([1e6 * ro / n, 1e6 * up / n])
    for _, envs in engines.values():
        envs.close()
    print("RESULT " + json.dumps(out), flush=True)


def summarize(res: dict[str, list[list[float]]], mlsh_mix: tuple[int, int]) -> dict[str, dict[str, list[float]]]:
    """Per row (and ``mlsh (run)``, the phases weighed as a run has them): per-round ``rollout``, ``update``,
    ``total`` µs per env step and ``ratio`` to the flat policy's total in the same round."""
    out: dict[str, dict[str, list[float]]] = {}
    for row, vals in res.items():
        out[row] = {"rollout": [v[0] for v in vals], "update": [v[1] for v in vals],
                    "total": [v[0] + v[1] for v in vals]}
    for tail in sorted({" @" + st for st in (split_row(r)[1] for r in res) if st} | {""}):
        if all(f"mlsh/{p}{tail}" in out for p in MLSH_PHASES):
            w, j = mlsh_mix
            a, b = out[f"mlsh/warmup{tail}"], out[f"mlsh/joint{tail}"]
            out[f"mlsh (run){tail}"] = {k: [(w * x + j * y) / (w + j) for x, y in zip(a[k], b[k], strict=True)]
                                        for k in ("rollout", "update", "total")}
    for name, row in out.items():  # the flat policy at the same settings, the same round
        st = split_row(name)[1]
        flat = out[FLAT + (f" @{st}" if st else "")]["total"]
        row["ratio"] = [t / f for t, f in zip(row["total"], flat, strict=True)]
    return out


def _med(xs: list[float], fmt: str = ".0f") -> str:
    return f"{statistics.median(xs):{fmt}}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2, help="alternations of the checkouts' workers")
    ap.add_argument("--per-worker", type=int, default=3, help="updates of every engine per worker")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline", metavar="REV", help="a git revision to measure side by side (a worktree)")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--variants", action="store_true",
                    help=f"also the designs not adopted ({', '.join(VARIANTS)}); not with --baseline")
    ap.add_argument("--settings", default="",
                    help=f"also every method at these settings over the preset's, comma-separated "
                         f"({', '.join(SETTINGS)}); each ratio is to the flat policy at the same settings")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    settings = tuple(x for x in args.settings.split(",") if x)
    unknown = [x for x in settings if x not in SETTINGS]
    if unknown:
        ap.error(f"--settings {','.join(unknown)}: not a setting of this benchmark; choose from {', '.join(SETTINGS)}")
    if args.worker:
        worker(args.per_worker, args.seed, args.variants, settings)
        return
    if args.rounds < 1 or args.per_worker < 1:
        ap.error("--rounds and --per-worker must be >= 1")
    if (args.variants or settings) and args.baseline:
        ap.error("--variants and --settings measure options a baseline's code may not have: run them without "
                 "--baseline")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    with checkouts(args.baseline, ap.error) as srcs:
        raw: dict[str, dict[str, list[list[float]]]] = {name: {} for name in srcs}
        for r in range(args.rounds):
            for name in (list(srcs) if r % 2 == 0 else list(srcs)[::-1]):
                res = run_worker(__file__, srcs[name], ["--per-worker", str(args.per_worker), "--seed", str(args.seed),
                                                        *(["--variants"] if args.variants else []),
                                                        *(["--settings", args.settings] if settings else [])])
                for row, vals in res.items():
                    raw[name].setdefault(row, []).extend(vals)
                print(f"round {r + 1}/{args.rounds} {name} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    mix = _mlsh_updates()
    per = {name: summarize(res, mix) for name, res in raw.items()}
    text = _report(args, per, load0, time.perf_counter() - t0, mix)
    print(text)
    if args.no_write:
        return
    write_keeping_findings(RESULTS, text)


def _report(args, per, load0: float, wall: float, mix: tuple[int, int]) -> str:
    import mujoco
    import numpy as np
    import torch

    from hatrl.runs import cpu_name

    cmd = " ".join(["python", "benchmarks/method_cost.py", *sys.argv[1:]])
    n = args.rounds * args.per_worker
    lines = [
        "# Training cost per env step of every method at the standard scale, against the flat policy's", "",
        f"`{cmd}`", "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores, shared (load average {load0:.1f} at the start); Python "
        f"{platform.python_version()}, torch {torch.__version__} (1 thread), numpy {np.__version__}, mujoco "
        f"{mujoco.__version__}; {time.strftime('%Y-%m-%d')}; {wall:.0f} s wall. This thread's CPU time, µs per env "
        f"step, median over {n} updates of 512 steps per row and checkout ({args.rounds} worker(s) per checkout, "
        f"alternated, {args.per_worker} rotating rounds each); the ratio to the flat policy (`gaussian`) is taken "
        f"per round. `mlsh (run)`: its phases weighed {mix[0]}:{mix[1]} (warm-up : joint updates per task sample). "
        f"Target for Option-Critic and MLSH: at most **{TARGET:.0f}x** the flat policy's cost.", "",
        "| checkout | method | rollout | update | total | / flat (median) | min-max |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rows_ in per.items():
        for row, v in rows_.items():
            lines.append(f"| {name} | {row} | {_med(v['rollout'])} | {_med(v['update'])} | {_med(v['total'])} | "
                         f"**{statistics.median(v['ratio']):.2f}x** | {min(v['ratio']):.2f}-{max(v['ratio']):.2f} |")
    for name, rows_ in per.items():
        at = {r: v for r, v in rows_.items() if split_row(r)[1]}
        if at:
            def own(r: str, v: dict[str, list[float]], rows_: dict = rows_) -> float:  # the row at the preset's
                base = rows_[split_row(r)[0]]["total"]
                return statistics.median([a / b for a, b in zip(v["total"], base, strict=True)])

            lines += ["", f"Total cost at other settings / at the standard preset's, per row ({name}, medians of the "
                      "per-round ratios): " + ", ".join(f"{r} {own(r, v):.2f}" for r, v in at.items()) + "."]
    if len(per) == 2:
        (b_name, b), (c_name, c) = per.items()
        lines += ["", f"Total cost, {c_name} / {b_name}, per row (medians): " + ", ".join(
            f"{row} {statistics.median(c[row]['total']) / statistics.median(b[row]['total']):.2f}"
            for row in c if row in b) + "."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
