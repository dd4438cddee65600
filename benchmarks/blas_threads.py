"""What numpy's BLAS threads cost a training update (the fix of ``hatrl.threads``), side by side in one process.

Numpy's OpenBLAS starts one thread per core. hatrl's closed-form updates are numpy GEMMs on small matrices
(minibatches of 32-64 rows, 256-wide layers), so extra threads only synchronize, and beside other runs (a sweep's
workers, the calibration's runs) they wait for busy cores. Before ``hatrl.threads.limit_threads`` every
``hatrl train`` and sweep job ran so (the calibration scripts did not: they start runs with ``OMP_NUM_THREADS=1``).

This builds HAT on AntContinuousGoal at the calibrated settings (the standard scale's), collects one rollout and
then alternates ``--rounds`` rounds of one PPO update with the BLAS on every core and on one thread (threadpoolctl),
in a rotating order; thread CPU time is not the measure here (waiting threads cost wall time, not this thread's
CPU), so it reports wall seconds per update, the median over rounds, and the ratio. Run it beside the machine's
usual load to see the contention (the figure depends on it); ``benchmarks/results/blas_threads.md``.

    python benchmarks/blas_threads.py --rounds 6
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "blas_threads.md"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    if a.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {a.rounds}")
    import torch
    from threadpoolctl import threadpool_info, threadpool_limits

    from hatrl.config import PPOConfig, TrainConfig
    from hatrl.experiments.scales import CALIBRATED_METHODS, CALIBRATED_POLICIES, SCALES
    from hatrl.runs import cpu_name
    from hatrl.train import build

    torch.set_num_threads(1)
    cores = os.cpu_count() or 1
    default = max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
    CALIBRATED_PPO = SCALES["standard-v1"].ppo  # the settings its results were measured at (1 env, 512 steps)
    cfg = TrainConfig(task="hatrl/AntContinuousGoal-v0", method="hat", seed=0, tensorboard=False,
                      policy_kwargs=dict(CALIBRATED_POLICIES["composite"]),
                      method_kwargs=dict(CALIBRATED_METHODS["hat"]),
                      ppo=PPOConfig(n_steps=512, **CALIBRATED_PPO))
    engine, envs = build(cfg, full_info=False)
    engine.use_kernels(CALIBRATED_PPO["kernels"])
    engine.reset(0)
    batch = engine.collect()
    times: dict[int, list[float]] = {default: [], 1: []}
    order = [default, 1]
    engine.update(batch)  # warm-up
    for r in range(a.rounds):
        for n in order[r % 2:] + order[:r % 2]:
            with threadpool_limits(limits=n, user_api="blas"):
                t = time.perf_counter()
                engine.update(batch)
                times[n].append(time.perf_counter() - t)
    envs.close()
    med = {n: statistics.median(v) for n, v in times.items()}
    load = os.getloadavg()[0]
    lines = ["# numpy's BLAS threads and a training update", "",
             f"`python benchmarks/blas_threads.py --rounds {a.rounds}`; {cpu_name()}, {cores} cores, load average "
             f"{load:.1f} at the end; {time.strftime('%Y-%m-%d %H:%M')}. HAT on AntContinuousGoal at the calibrated "
             "settings (512 steps, minibatch 32, 10 epochs: 160 minibatch steps), one PPO update of one collected "
             "rollout per measurement, wall seconds, median over the rounds (min-max), the two settings alternated.",
             "", "| BLAS threads | seconds per update | min-max |", "|---:|---:|---|"]
    for n in (default, 1):
        lines.append(f"| {n}{' (OpenBLAS default)' if n == default else ' (hatrl.threads)'} | {med[n]:.3f} | "
                     f"{min(times[n]):.3f}-{max(times[n]):.3f} |")
    lines += ["", f"One thread is **{med[default] / med[1]:.2f}x** as fast as {default}."]
    text = "\n".join(lines) + "\n"
    print(text)
    if not a.no_write:
        RESULTS.write_text(text)


if __name__ == "__main__":
    main()
