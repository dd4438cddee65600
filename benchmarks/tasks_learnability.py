"""Is every hatrl task learnable? Flat PPO from scratch on each pretraining and transfer task.

Each of the 11 tasks (``hatrl.envs.TASKS``) trains ``hatrl train --method gaussian`` with the engine's default
PPO settings (2048 steps per update, minibatch 64, 10 epochs, lr 3e-4, observation and reward normalization),
1 env, 1 torch thread, one run at a time, each in its own subprocess. Beside each run, two reference policies
are measured on the same task (``--ref-episodes`` episodes, fixed seeds): uniform random actions and zero
action (stand still / lie still), so a curve can be read against what doing nothing earns.

Resumable: a run directory that already holds a run is continued with ``--resume`` (it no-ops when complete),
so killing this script and starting it again loses at most the updates since a run's last checkpoint.

    nohup python benchmarks/tasks_learnability.py > runs/learnability.log 2>&1 &   # ~1 h here
    python benchmarks/tasks_learnability.py --summarize-only       # re-read the runs, train nothing

Writes ``benchmarks/results/tasks_learnability.md`` (table), ``tasks_learnability.csv`` (every run's curve:
task, env_steps, episode_return_mean, episode_length_mean) and ``tasks_learnability.png`` (one panel per task).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
NAME = "tasks_learnability"
COUNTERPARTS = {"Ant-v5": "ant", "Walker2d-v5": "walker", "HalfCheetah-v5": "cheetah"}
"""The stock Gymnasium envs our task families are built on: the same learner and budget on them calibrates what
the budget can show."""
FINDINGS = "## Findings"
"""Everything from this heading on in the results file is kept when the script rewrites it."""


STEPS_PER_UPDATE = 2048
"""The engine's default rollout (n_steps 2048 x 1 env), which these runs use."""


def is_complete(run: Path, steps: int) -> bool:
    """Whether ``run`` already holds all of its updates (read from progress.csv; no checkpoint is loaded)."""
    progress = run / "progress.csv"
    if not progress.exists():
        return False
    with open(progress, newline="") as fh:
        return sum(1 for _ in csv.DictReader(fh)) >= steps // STEPS_PER_UPDATE


def run_one(task_id: str, steps: int, seed: int, out: Path) -> tuple[float, bool]:
    """Train (or continue) one run in a subprocess; return the wall time of this call (s) and whether the run
    was already complete (then nothing trained)."""
    if is_complete(out, steps):
        return 0.0, True
    cmd = [sys.executable, "-m", "hatrl.cli", "train", "--task", task_id, "--method", "gaussian",
           "--steps", str(steps), "--seed", str(seed), "--out", str(out), "--quiet", "--tensorboard", "false",
           "--torch-threads", "1", "--checkpoint-every", "5"]
    if (out / "config.json").exists():
        cmd.append("--resume")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{task_id} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return wall, "already complete" in proc.stderr


def reference_returns(task_id: str, episodes: int) -> dict[str, float]:
    """Mean episode return (and length) of uniform random actions and of the zero action."""
    import gymnasium as gym

    import hatrl  # noqa: F401

    env = gym.make(task_id)
    out: dict[str, float] = {}
    for name in ("random", "zero"):
        rets, lens = [], []
        for ep in range(episodes):
            env.reset(seed=1000 + ep)
            env.action_space.seed(ep)
            total, n, done = 0.0, 0, False
            while not done:
                a = env.action_space.sample() if name == "random" else np.zeros(env.action_space.shape, np.float32)
                _, r, term, trunc, _ = env.step(a)
                total, n, done = total + float(r), n + 1, term or trunc
            rets.append(total)
            lens.append(n)
        out[name], out[name + "_len"] = float(np.mean(rets)), float(np.mean(lens))
    env.close()
    return out


def distance_covered(run: Path, episodes: int) -> float:
    """Mean torso x (m) at the end of ``episodes`` episodes of the run's final deterministic policy (terrain tasks:
    how far along the slopes, walls or terraces it gets; they start 2-5 m ahead)."""
    import torch

    from hatrl.runs import load_checkpoint, read_config
    from hatrl.train import build

    cfg = read_config(run)
    st = load_checkpoint(run)["engine"]
    engine, envs = build(cfg, n_envs=1, vector="sync")
    try:
        engine.policy.load_state_dict(st["policy"])
        engine.obs_norm.load_state_dict(st["obs_norm"])
        policy = engine.policy.eval()
        raw, _ = envs.reset(seed=123)
        state = policy.initial_state(1)
        ends: list[float] = []
        with torch.no_grad():
            while len(ends) < episodes:
                obs = engine.obs_norm.normalize(raw)
                o = {k: torch.from_numpy(v) for k, v in obs.items()} if isinstance(obs, dict) \
                    else torch.from_numpy(obs)
                step = policy.act(o, state, deterministic=True)
                raw, _, term, trunc, info = envs.step(np.clip(step.actions.numpy(), engine.act_low, engine.act_high))
                if (term | trunc)[0]:  # SAME_STEP autoreset: the ended episode's info is under final_info
                    ends.append(float(info["final_info"]["x_position"][0]))
    finally:
        envs.close()
    return float(np.mean(ends))


def summarize(run: Path, window: int) -> dict[str, float]:
    from hatrl.analysis.curves import read_progress

    p = read_progress(run)
    ret, length = p["episode_return_mean"], p["episode_length_mean"]
    ok = np.flatnonzero(~np.isnan(ret))
    first, last = ok[:window], ok[-window:]
    return {"steps": int(p["env_steps"][-1]), "updates": len(ret), "initial": float(np.mean(ret[first])),
            "final": float(np.mean(ret[last])), "best": float(np.nanmax(ret)),
            "len_initial": float(np.mean(length[first])), "len_final": float(np.mean(length[last])),
            "sps": float(np.nanmean(p["sps"]))}


def write_curves_csv(runs: dict[str, Path], path: Path) -> None:
    from hatrl.analysis.curves import read_progress

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["task", "env_steps", "episode_return_mean", "episode_length_mean"])
        for name, run in runs.items():
            p = read_progress(run)
            for s, r, n in zip(p["env_steps"], p["episode_return_mean"], p["episode_length_mean"], strict=True):
                w.writerow([name, int(s), f"{r:.2f}", f"{n:.1f}"])


def plot(runs: dict[str, Path], refs: dict[str, dict[str, float]], path: Path, steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hatrl.analysis.curves import ema, read_progress

    n = len(runs)
    cols = 4
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
    for ax, (name, run) in zip(axes.flat, runs.items(), strict=False):
        p = read_progress(run)
        x, y = p["env_steps"] / 1e3, p["episode_return_mean"]
        (line,) = ax.plot(x, ema(y, 0.2), label="PPO (gaussian)")
        ax.plot(x, y, color=line.get_color(), alpha=0.3, linewidth=0.8)
        if name in refs:
            ax.axhline(refs[name]["random"], color="gray", linestyle="--", linewidth=0.8, label="random")
            ax.axhline(refs[name]["zero"], color="black", linestyle=":", linewidth=0.8, label="zero action")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.supxlabel("environment steps (thousands)", fontsize=9)
    fig.supylabel("training episode return (mean of last 10)", fontsize=9)
    fig.suptitle(f"Flat PPO from scratch, 1 seed, {steps // 1000}k steps", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    from hatrl.envs import TASKS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=100_000, help="env steps per task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", nargs="+", default=None, help="task names (default: all of hatrl.envs.TASKS)")
    ap.add_argument("--runs", default=str(HERE.parent / "runs" / "learnability"), help="where the run directories go")
    ap.add_argument("--window", type=int, default=5, help="updates averaged for the initial and final return")
    ap.add_argument("--ref-episodes", type=int, default=3, help="episodes per reference policy")
    ap.add_argument("--summarize-only", action="store_true", help="re-read existing runs, train nothing")
    ap.add_argument("--eval-episodes", type=int, default=3,
                    help="deterministic episodes of each final walker / cheetah policy, for the distance covered")
    ap.add_argument("--no-counterparts", action="store_true",
                    help="skip the stock counterparts (Ant-v5, Walker2d-v5, HalfCheetah-v5) trained for calibration")
    args = ap.parse_args()
    names = args.tasks or list(TASKS)
    if not args.no_counterparts and not args.tasks:
        names += list(COUNTERPARTS)
    env_id = {**{n: t.id for n, t in TASKS.items()}, **{n: n for n in COUNTERPARTS}}
    root = Path(args.runs)
    root.mkdir(parents=True, exist_ok=True)
    runs = {name: root / f"{name}-s{args.seed}-{args.steps // 1000}k" for name in names}
    walls_file, refs_file = root / "walls.json", root / "refs.json"
    walls = json.loads(walls_file.read_text()) if walls_file.exists() else {}
    refs = json.loads(refs_file.read_text()) if refs_file.exists() else {}

    for name, run in runs.items():
        if name not in refs:
            refs[name] = reference_returns(env_id[name], args.ref_episodes)
            refs_file.write_text(json.dumps(refs, indent=1))
        if args.summarize_only:
            continue
        wall, complete = run_one(env_id[name], args.steps, args.seed, run)
        if complete:
            print(f"{name}: already complete", flush=True)
            continue
        walls[name] = walls.get(name, 0.0) + wall  # summed over resumed calls
        walls_file.write_text(json.dumps(walls, indent=1))
        print(f"{name}: {wall:.0f} s this call", flush=True)

    done = {name: run for name, run in runs.items() if (run / "progress.csv").exists()}
    rows = {name: summarize(run, args.window) for name, run in done.items()}
    distances_file = root / "distances.json"
    distances = json.loads(distances_file.read_text()) if distances_file.exists() else {}
    for name, run in done.items():
        family = TASKS[name].family if name in TASKS else COUNTERPARTS[name]
        if family != "ant" and name not in distances and is_complete(run, args.steps):
            distances[name] = distance_covered(run, args.eval_episodes)
            distances_file.write_text(json.dumps(distances, indent=1))
    lines = ["| task | family | role | env steps | initial return | final return | best | zero action | random "
             "| episode length initial → final | distance (m) | wall (s) |", "|" + "---|" * 12]
    for name, r in rows.items():
        ref = refs[name]
        family, role = (TASKS[name].family, TASKS[name].role) if name in TASKS else (COUNTERPARTS[name], "stock")
        lines.append(f"| {name} | {family} | {role} | {r['steps']} | {r['initial']:.0f} | {r['final']:.0f} | "
                     f"{r['best']:.0f} | {ref['zero']:.0f} | {ref['random']:.0f} | "
                     f"{r['len_initial']:.0f} → {r['len_final']:.0f} | "
                     f"{f'{distances[name]:.1f}' if name in distances else '-'} | "
                     f"{walls.get(name, float('nan')):.0f} |")
    table = "\n".join(lines)
    print(table)
    RESULTS.mkdir(exist_ok=True)
    write_curves_csv(done, RESULTS / f"{NAME}.csv")
    plot(done, refs, RESULTS / f"{NAME}.png", args.steps)

    import gymnasium
    import mujoco
    import torch

    from hatrl import __version__

    md = [
        "# Is every task learnable? Flat PPO from scratch",
        "",
        f"`python benchmarks/tasks_learnability.py --steps {args.steps} --seed {args.seed}` (runs in {root})",
        "",
        f"Machine: {platform.platform()}, {os.cpu_count()} cores shared with other jobs (wall times indicative "
        f"only), Python {platform.python_version()}, torch {torch.__version__}, gymnasium {gymnasium.__version__}, "
        f"mujoco {mujoco.__version__}, hatrl {__version__}; {time.strftime('%Y-%m-%d')}.",
        "",
        "`hatrl train --method gaussian`, the engine's default PPO settings (2048 steps per update, minibatch 64, "
        "10 epochs,",
        "lr 3e-4, observation and reward normalization), 1 env, 1 torch thread, seed "
        f"{args.seed}. Returns are training returns",
        f"(stochastic policy, mean of the last 10 episodes per update), first / last {args.window} updates. "
        f"*zero action* and *random*: mean return of {args.ref_episodes} episodes of those fixed policies.",
        f"*distance*: torso x at the end of {args.eval_episodes} episodes of the final deterministic policy (walker "
        "and cheetah; the slopes start 2 m ahead, the first wall 3-5 m, the first terrace step 4-6 m).",
        "",
        table,
        "",
        f"![curves]({NAME}.png)",
        "",
        f"Curves: `{NAME}.csv`.",
        "",
    ]
    out = RESULTS / f"{NAME}.md"
    old = out.read_text() if out.exists() else ""
    if FINDINGS in old:  # hand-written findings survive a rerun
        md += [old[old.index(FINDINGS):]]
    out.write_text("\n".join(md))
    print(f"wrote {RESULTS / (NAME + '.md')}, .csv and .png")


if __name__ == "__main__":
    main()
