"""hatrl PPO vs stable-baselines3 PPO, side by side in one invocation, same hyperparameters.

Both: n_envs envs (default 1), 2048 steps per env per update, minibatch 64, 10 epochs, lr 3e-4, gamma 0.99,
lambda 0.95, clip 0.2, 64x64 tanh actor and critic (separate), observation + reward normalization (SB3's
VecNormalize, clip 10; hatrl's default), one torch thread each. Every job runs in its own subprocess, so peak RSS is
that process's ``ru_maxrss`` and neither library warms the other's caches.

Phase 1 (throughput): ``--speed-steps`` env steps per run, ``--speed-reps`` pairs of runs per env. ``--pairing
alternate`` (default): one job at a time, hatrl and SB3 alternated, on an otherwise idle machine; the ratio of the
medians. ``concurrent``: each pair is hatrl and SB3 started at the same time, one per core, and the ratio is the
median of the per-pair ratios. This machine is a shared VM whose speed drifts by up to +-30% within minutes, so a
single run's ratio moves by ~0.2 either way; concurrent pairs did not remove that (the two cores drift apart
too) and slow both by sharing the cache, so alternation stays the default and the results say how many runs.
Phase 2 (learning): ``--learn-steps`` env steps, ``--seeds`` seeds per library per env (``--jobs`` at a time); the
final return is the mean of the last 10 training episodes (raw rewards, as SB3's Monitor counts them).

    python benchmarks/ppo_vs_sb3.py                       # the full benchmark (about an hour here)
    python benchmarks/ppo_vs_sb3.py --learn-steps 0       # throughput and memory only (a few minutes)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "ppo_vs_sb3.md"
LEARNING = "Learning"
HYPER = dict(n_steps=2048, minibatch=64, n_epochs=10, lr=3e-4, gamma=0.99, gae_lambda=0.95, clip=0.2)


# ----------------------------------------------------------------------------- workers (run in subprocesses)

_SIM_CPU = [0.0]


def _time_simulation(env_id: str) -> None:
    """Accumulate the CPU time spent inside ``env_id``'s own ``step`` (MuJoCo and the env's reward and
    observation code; wrappers and vector envs excluded) in ``_SIM_CPU``: the simulator's share of a training
    run, on the trajectories that run actually visits."""
    import importlib

    import gymnasium as gym

    mod, name = gym.spec(env_id).entry_point.split(":")
    cls = getattr(importlib.import_module(mod), name)
    step = cls.step

    def timed(self, action):
        c = time.process_time()
        try:
            return step(self, action)
        finally:
            _SIM_CPU[0] += time.process_time() - c

    cls.step = timed

def worker_hatrl(env_id: str, steps: int, seed: int, n_envs: int, out: Path, vector: str = "sync") -> dict:
    import torch

    from hatrl.analysis.curves import read_progress
    from hatrl.config import PPOConfig, TrainConfig
    from hatrl.train import train

    torch.set_num_threads(1)
    # SB3's set-up (imports, model construction) happens before its timer starts; do ours before our timer too:
    # the first Adam construction imports torch._dynamo (~1.5 s), the first make compiles the MuJoCo model.
    import gymnasium as gym

    torch.optim.Adam([torch.zeros(1, requires_grad=True)], fused=True)
    gym.make(env_id).close()
    cfg = TrainConfig(task=env_id, method="gaussian", total_steps=steps, seed=seed, n_envs=n_envs, vector=vector,
                      tensorboard=False, ppo=PPOConfig(n_steps=HYPER["n_steps"], minibatch_size=HYPER["minibatch"],
                                                       n_epochs=HYPER["n_epochs"], lr=HYPER["lr"]))
    _time_simulation(env_id)
    t0, c0 = time.perf_counter(), time.process_time()
    train(cfg, out / "run", progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    p = read_progress(out / "run")
    return {"steps": int(p["env_steps"][-1]), "wall": wall, "cpu": cpu, "sim_cpu": _SIM_CPU[0],
            "final_return": float(p["episode_return_mean"][-1])}


def worker_sb3(env_id: str, steps: int, seed: int, n_envs: int, out: Path, vector: str = "sync") -> dict:
    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    torch.set_num_threads(1)
    vec_cls = SubprocVecEnv if vector == "async" else DummyVecEnv
    venv = VecNormalize(make_vec_env(env_id, n_envs=n_envs, seed=seed, vec_env_cls=vec_cls), norm_obs=True,
                        norm_reward=True,
                        clip_obs=10.0, clip_reward=10.0, gamma=HYPER["gamma"])
    model = PPO("MlpPolicy", venv, n_steps=HYPER["n_steps"], batch_size=HYPER["minibatch"],
                n_epochs=HYPER["n_epochs"], learning_rate=HYPER["lr"], gamma=HYPER["gamma"],
                gae_lambda=HYPER["gae_lambda"], clip_range=HYPER["clip"], ent_coef=0.0, vf_coef=0.5,
                max_grad_norm=0.5, seed=seed, device="cpu", verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh))
    _time_simulation(env_id)
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    eps = [e["r"] for e in list(model.ep_info_buffer)[-10:]]
    return {"steps": int(model.num_timesteps), "wall": wall, "cpu": cpu, "sim_cpu": _SIM_CPU[0],
            "final_return": float(np.mean(eps)) if eps else float("nan")}


# ----------------------------------------------------------------------------- orchestration

def run_job(lib: str, env_id: str, steps: int, seed: int, n_envs: int, vector: str = "sync") -> dict:
    """One training job in a fresh subprocess; returns its result plus the process's peak RSS."""
    with tempfile.TemporaryDirectory() as d:
        res_file = Path(d) / "res.json"
        cmd = [sys.executable, __file__, "--worker", lib, "--env", env_id, "--steps", str(steps),
               "--seed", str(seed), "--n-envs", str(n_envs), "--vector", vector, "--worker-out", d]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read() if proc.stderr else ""
        if proc.returncode != 0 or not res_file.exists():
            raise RuntimeError(f"{lib} {env_id} seed {seed} failed ({proc.returncode}):\n{err[-3000:]}")
        res = json.loads(res_file.read_text())
    # With subprocess envs the training process's own CPU time leaves the simulation out; the job's whole tree
    # (wait4 counts the reaped workers too, set-up included) is the CPU figure then.
    tree_cpu = usage.ru_utime + usage.ru_stime
    res.update(lib=lib, env=env_id, seed=seed, peak_rss_mb=usage.ru_maxrss / 1024, sps=res["steps"] / res["wall"],
               cpu_sps=res["steps"] / (res["cpu"] if vector == "sync" else tree_cpu))
    return res


def _us_per_step(runs: list[dict], key: str) -> float:
    """Median over runs of ``key`` (CPU seconds) per env step, in microseconds."""
    return 1e6 * statistics.median(r[key] / r["steps"] for r in runs)


def versions() -> dict:
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    import hatrl

    return {"hatrl": hatrl.__version__, "stable-baselines3": stable_baselines3.__version__,
            "torch": torch.__version__, "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__,
            "python": platform.python_version()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", nargs="+", default=["Ant-v5", "HalfCheetah-v5"])
    ap.add_argument("--n-envs", type=int, default=1)
    ap.add_argument("--vector", choices=["sync", "async"], default="sync",
                    help="sync: envs in the training process (SB3 DummyVecEnv); async: one subprocess per env "
                         "(SB3 SubprocVecEnv, hatrl AsyncVectorEnv)")
    ap.add_argument("--speed-steps", type=int, default=2048 * 10)
    ap.add_argument("--speed-reps", type=int, default=5)
    ap.add_argument("--pairing", choices=["alternate", "concurrent"], default="alternate",
                    help="throughput runs: one job at a time, alternated (default), or hatrl and SB3 at the same "
                         "time, one per core")
    ap.add_argument("--learn-steps", type=int, default=300_000, help="learning budget per run")
    ap.add_argument("--learn-steps-ant", type=int, default=None,
                    help="learning budget for Ant-v5 (default: --learn-steps); Ant costs ~2x per step")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="learning seeds are first-seed .. first-seed + seeds - 1 (to add seeds to a table)")
    ap.add_argument("--jobs", type=int, default=2, help="learning jobs at a time (throughput runs are serial)")
    ap.add_argument("--out", type=Path, default=None,
                    help="results file (default benchmarks/results/ppo_vs_sb3.md for 1 sync env, "
                         "ppo_vs_sb3_<vector><n-envs>.md otherwise)")
    ap.add_argument("--worker", choices=["hatrl", "sb3"], help=argparse.SUPPRESS)
    ap.add_argument("--env", help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args()

    if a.worker:
        fn = {"hatrl": worker_hatrl, "sb3": worker_sb3}[a.worker]
        res = fn(a.env, a.steps, a.seed, a.n_envs, a.worker_out, a.vector)
        (a.worker_out / "res.json").write_text(json.dumps(res))
        return

    speed: dict[tuple[str, str], list[dict]] = {}
    pair_ratios: dict[str, list[float]] = {}
    for env_id in a.envs:
        for rep in range(a.speed_reps):
            libs = ("hatrl", "sb3") if rep % 2 == 0 else ("sb3", "hatrl")
            if a.pairing == "concurrent":
                with ThreadPoolExecutor(2) as pool:
                    futs = {lib: pool.submit(run_job, lib, env_id, a.speed_steps, 100 + rep, a.n_envs, a.vector)
                            for lib in libs}
                    got = {lib: f.result() for lib, f in futs.items()}
            else:
                got = {lib: run_job(lib, env_id, a.speed_steps, seed=100 + rep, n_envs=a.n_envs, vector=a.vector)
                       for lib in libs}
            for lib in libs:
                r = got[lib]
                speed.setdefault((env_id, lib), []).append(r)
                print(f"[speed] {env_id:15s} {lib:6s} rep {rep}: {r['cpu_sps']:7.0f} env-steps per CPU-s "
                      f"({r['sps']:.0f} per wall-s; simulation {1e6 * r['sim_cpu'] / r['steps']:.0f} us, the rest "
                      f"{1e6 * (r['cpu'] - r['sim_cpu']) / r['steps']:.0f} us per step), peak RSS "
                      f"{r['peak_rss_mb']:.0f} MB", flush=True)
            pair_ratios.setdefault(env_id, []).append(got["hatrl"]["cpu_sps"] / got["sb3"]["cpu_sps"])
            print(f"[speed] {env_id:15s} pair {rep}: ratio {pair_ratios[env_id][-1]:.2f}", flush=True)

    learn: dict[tuple[str, str], list[dict]] = {}
    if a.learn_steps > 0:
        budget = {e: (a.learn_steps_ant if e.startswith("Ant") and a.learn_steps_ant else a.learn_steps)
                  for e in a.envs}
        seeds = range(a.first_seed, a.first_seed + a.seeds)
        jobs = [(lib, env_id, s) for env_id in a.envs for s in seeds for lib in ("hatrl", "sb3")]
        with ThreadPoolExecutor(a.jobs) as pool:
            futs = {pool.submit(run_job, lib, env_id, budget[env_id], s, a.n_envs, a.vector): (lib, env_id, s)
                    for lib, env_id, s in jobs}
            for f, (lib, env_id, s) in futs.items():
                r = f.result()
                learn.setdefault((env_id, lib), []).append(r)
                print(f"[learn] {env_id:15s} {lib:6s} seed {s}: final return {r['final_return']:8.1f} "
                      f"({r['sps']:.0f} env-steps/s with {a.jobs} jobs sharing the CPU)", flush=True)

    lines = [f"# hatrl PPO vs stable-baselines3 PPO ({time.strftime('%Y-%m-%d')})", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
             + ", ".join(f"{k} {v}" for k, v in versions().items()), "",
             f"Command: `python benchmarks/ppo_vs_sb3.py {' '.join(sys.argv[1:])}`", "",
             f"Same hyperparameters for both: n_envs {a.n_envs} ({a.vector}: "
             + ("in the training process" if a.vector == "sync" else "one subprocess per env") + "), "
             + ", ".join(f"{k} {v}" for k, v in HYPER.items())
             + ", 64x64 tanh actor and critic, obs+reward normalization, 1 torch thread. "
             f"Throughput: {a.speed_steps} env steps per run (the learn()/train() call; imports and model construction "
             "happen before the timer for both), "
             + (f"{a.speed_reps} pairs of runs, each pair hatrl and SB3 started together, one per core (both meet "
                "the same machine: this shared VM's speed drifts within minutes); the ratio is the median of the "
                "per-pair ratios (range in brackets), the env-steps columns medians per library; "
                if a.pairing == "concurrent" else
                f"median of {a.speed_reps} alternated runs per library, one job at a time; ")
             + "counted per "
             + ("second of the training process's CPU time (the machine is shared: CPU time is what other jobs "
                "cannot inflate; both run single-threaded) and, for reference, per wall second."
                if a.vector == "sync" else
                "wall second (subprocess envs run beside the learner: wall time is what they buy) and, for "
                "reference, per CPU second of the whole job (training process and env workers, set-up included).")
             + " Peak RSS: the training process's maximum resident set. Simulation: CPU time inside the env's own "
             "`step` (MuJoCo plus the env's reward and observation code) during the same training runs; the rest is "
             "the library (policy, learner, vector env, normalization). SB3's time per step over hatrl's simulation "
             "alone is the ratio a learner that cost nothing would reach.",
             "",
             ("| env | hatrl env-steps/CPU-s | SB3 env-steps/CPU-s | ratio | ratio (wall) | hatrl peak RSS (MB) "
              "| SB3 peak RSS (MB) |" if a.vector == "sync" else
              "| env | hatrl env-steps/s (wall) | SB3 env-steps/s (wall) | ratio (wall) | ratio (CPU) | "
              "hatrl peak RSS (MB) | SB3 peak RSS (MB) |")
             + " hatrl us/step: simulation + the rest | SB3 us/step: simulation + the rest "
             "| bound: SB3 / hatrl's simulation |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for env_id in a.envs if speed else ():  # --speed-reps 0: the learning table only
        h = statistics.median(r["cpu_sps"] for r in speed[(env_id, "hatrl")])
        s = statistics.median(r["cpu_sps"] for r in speed[(env_id, "sb3")])
        hw = statistics.median(r["sps"] for r in speed[(env_id, "hatrl")])
        sw = statistics.median(r["sps"] for r in speed[(env_id, "sb3")])
        hm = max(r["peak_rss_mb"] for r in speed[(env_id, "hatrl")])
        sm = max(r["peak_rss_mb"] for r in speed[(env_id, "sb3")])
        hr, sr = speed[(env_id, "hatrl")], speed[(env_id, "sb3")]
        h_sim, s_sim = _us_per_step(hr, "sim_cpu"), _us_per_step(sr, "sim_cpu")
        h_tot, s_tot = _us_per_step(hr, "cpu"), _us_per_step(sr, "cpu")
        split = f"| {h_sim:.0f} + {h_tot - h_sim:.0f} | {s_sim:.0f} + {s_tot - s_sim:.0f} | {s_tot / h_sim:.2f} |"
        if a.vector == "sync":
            pr = pair_ratios[env_id]
            ratio = (f"**{statistics.median(pr):.2f}** [{min(pr):.2f}, {max(pr):.2f}]" if a.pairing == "concurrent"
                     else f"**{h / s:.2f}**")
            lines.append(f"| {env_id} | {h:.0f} | {s:.0f} | {ratio} | {hw / sw:.2f} | {hm:.0f} | {sm:.0f} "
                         + split)
        else:  # (the simulation runs in the env workers there: not in the training process's time)
            lines.append(f"| {env_id} | {hw:.0f} | {sw:.0f} | **{hw / sw:.2f}** | {h / s:.2f} | {hm:.0f} | {sm:.0f} "
                         "| | | |")
    if not speed:
        lines = lines[:6] + ["Same hyperparameters for both: " + ", ".join(f"{k} {v}" for k, v in HYPER.items())
                             + ", 64x64 tanh, obs+reward normalization, 1 torch thread. No throughput runs "
                             "(--speed-reps 0)."]
    if learn:
        which = "" if a.first_seed == 0 else f" ({seeds.start}-{seeds.stop - 1})"
        lines += ["", f"{LEARNING}, {a.seeds} seeds{which} (final return = mean of the last 10 training episodes; "
                  "mean ± std "
                  "over seeds, then each seed):", "",
                  "| env | env steps | hatrl | SB3 | hatrl seeds | SB3 seeds |", "|---|---|---|---|---|---|"]
        for env_id in a.envs:
            cells = []
            for lib in ("hatrl", "sb3"):
                v = [r["final_return"] for r in sorted(learn[(env_id, lib)], key=lambda r: r["seed"])]
                cells.append((f"{statistics.mean(v):.0f} ± {statistics.pstdev(v):.0f}",
                              ", ".join(f"{x:.0f}" for x in v)))
            lines.append(f"| {env_id} | {budget[env_id]} | {cells[0][0]} | {cells[1][0]} | {cells[0][1]} "
                         f"| {cells[1][1]} |")
    out = a.out or (RESULTS if (a.n_envs, a.vector) == (1, "sync")
                    else RESULTS.with_name(f"ppo_vs_sb3_{a.vector}{a.n_envs}.md"))
    a.out = out
    text = "\n".join(lines) + "\n"
    if not learn and out.exists():  # a throughput-only rerun keeps the learning table and findings after it
        m = re.search(rf"^{LEARNING}", out.read_text(), flags=re.M)
        if m:
            text += "\n" + out.read_text()[m.start():]
    print("\n" + text)
    out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
