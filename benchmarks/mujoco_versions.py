"""Do the tasks' physics change between MuJoCo versions? Fixed-seed rollouts of every task under each version.

For each version (default: 4.0.1, which produced ``results/quick/``, and the locked one) the script installs
MuJoCo alone into ``benchmarks/.cache/mujoco-<version>`` (``pip install --target``, gitignored) and records, in
a subprocess whose ``PYTHONPATH`` puts that copy first, the same rollouts of every hatrl task and of its
Gymnasium counterpart: ``--seeds`` episodes each of

- *zero*: the zero action for ``--steps`` steps (the robot settles and stands or lies: smooth dynamics, so
  differences here are the engine's, not chaos amplifying a rounding difference);
- *random*: uniform random actions from a seeded generator (contacts, falls, obstacles: chaotic, so the first
  step where two versions differ, and how fast the difference grows, is what is read).

Then it compares every version with the first: the first step whose observation differs, the largest
observation difference over the first 1, 10 and 100 steps, the episode return, the episode length and, for the
random rollouts, the return averaged over seeds (what a result aggregated over episodes would see).

    python benchmarks/mujoco_versions.py                      # 4.0.1 vs 4.1.0, ~2 min here
    python benchmarks/mujoco_versions.py --versions 4.0.1 4.1.0 --seeds 5 --steps 300

Writes ``benchmarks/results/mujoco_versions.md`` (everything from its "## Findings" heading on is kept).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CACHE = HERE / ".cache"
RESULTS = HERE / "results" / "mujoco_versions.md"
FINDINGS = "## Findings"
"""Everything from this heading on in the results file is kept when the script rewrites it."""
PACKAGES = ("mujoco", "mujoco-core", "mujoco-studio", "mujoco-studio-wasm")
"""MuJoCo 4's distributions, installed together at one version (``mujoco`` alone pulls the others unpinned)."""
STOCK = ("Ant-v5", "Walker2d-v5", "HalfCheetah-v5")


def install(version: str) -> Path:
    """MuJoCo ``version`` alone (no dependencies: numpy etc. come from this interpreter) in the cache."""
    target = CACHE / f"mujoco-{version}"
    if not (target / "mujoco").is_dir():
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                        *(f"{p}=={version}" for p in PACKAGES)], check=True)
    return target


def _flat(obs) -> np.ndarray:
    if isinstance(obs, dict):
        return np.concatenate([np.ravel(obs[k]) for k in sorted(obs)])
    return np.ravel(obs)


def record(out: str, seeds: int, steps: int) -> None:
    """The rollouts under the MuJoCo this interpreter imports, as one ``.npz`` (key ``task/kind/seed/field``)."""
    import gymnasium as gym
    import mujoco

    import hatrl  # noqa: F401  (registers the tasks)
    from hatrl.envs import TASKS

    arrays: dict[str, np.ndarray] = {"mujoco_version": np.array(mujoco.__version__)}
    ids = [t.id for t in TASKS.values()] + list(STOCK)
    for task_id in ids:
        env = gym.make(task_id)
        for kind in ("zero", "random"):
            for seed in range(seeds):
                rng = np.random.default_rng(1000 + seed)
                obs, _ = env.reset(seed=seed)
                lo, hi = env.action_space.low, env.action_space.high
                traj, rewards = [_flat(obs)], []
                for _ in range(steps):
                    action = np.zeros_like(lo) if kind == "zero" else rng.uniform(lo, hi).astype(lo.dtype)
                    obs, reward, terminated, truncated, _ = env.step(action)
                    traj.append(_flat(obs))
                    rewards.append(reward)
                    if terminated or truncated:
                        break
                key = f"{task_id}/{kind}/{seed}"
                arrays[f"{key}/obs"] = np.asarray(traj)
                arrays[f"{key}/reward"] = np.asarray(rewards)
        env.close()
    np.savez_compressed(out, **arrays)


def run_version(version: str, seeds: int, steps: int) -> dict[str, np.ndarray]:
    target = install(version)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "rollouts.npz")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}
        subprocess.run([sys.executable, __file__, "--record", out, "--seeds", str(seeds), "--steps", str(steps)],
                       check=True, env=env)
        with np.load(out) as data:
            arrays = {k: data[k] for k in data.files}
    got = str(arrays["mujoco_version"])
    if got != version:
        raise SystemExit(f"asked for mujoco {version} but the recording imported {got}: check PYTHONPATH")
    return arrays


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray], seeds: int) -> list[dict]:
    """One row per (task, kind): the comparison of ``b`` against ``a`` over the seeds."""
    rows = []
    keys = sorted({k.rsplit("/", 2)[0] for k in a if k.endswith("/obs")})
    for key in keys:
        task, kind = key.rsplit("/", 1)
        first_diff, first_big, dmax = [], [], {1: 0.0, 10: 0.0, 100: 0.0}
        ret_a, ret_b, len_a, len_b = [], [], [], []
        for s in range(seeds):
            oa, ob = a[f"{key}/{s}/obs"], b[f"{key}/{s}/obs"]
            n = min(len(oa), len(ob))
            diff = np.abs(oa[:n] - ob[:n]).max(axis=1)
            for dest, tol in ((first_diff, 0.0), (first_big, 1e-6)):
                nz = np.flatnonzero(diff > tol)
                dest.append(int(nz[0]) if len(nz) else n)
            for h in dmax:
                dmax[h] = max(dmax[h], float(diff[: h + 1].max()))
            ret_a.append(float(a[f"{key}/{s}/reward"].sum()))
            ret_b.append(float(b[f"{key}/{s}/reward"].sum()))
            len_a.append(len(oa) - 1)
            len_b.append(len(ob) - 1)
        identical = all(np.array_equal(a[f"{key}/{s}/obs"], b[f"{key}/{s}/obs"]) for s in range(seeds))
        rows.append({"task": task, "kind": kind, "identical": identical, "first_diff": min(first_diff),
                     "first_big": min(first_big),
                     "dmax": dmax, "ret_a": ret_a, "ret_b": ret_b, "len_a": len_a, "len_b": len_b})
    return rows


def _mse(x: list[float], digits: int = 1) -> str:
    """``mean ± standard error``."""
    x = np.asarray(x, dtype=float)
    se = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0
    return f"{x.mean():.{digits}f} ± {se:.{digits}f}"


def _welch(a: list[float], b: list[float]) -> float:
    """Welch's t of two samples (0 when both are constant and equal)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)) if min(len(a), len(b)) > 1 else 0.0
    return float((b.mean() - a.mean()) / se) if se > 0 else 0.0


def write(rows: list[dict], versions: list[str], seeds: int, steps: int) -> str:
    import gymnasium

    from hatrl.runs import cpu_name

    cpu = cpu_name()
    a, b = versions[0], versions[-1]
    lines = [
        f"# Task physics across MuJoCo versions: {a} vs {b}", "",
        f"`python benchmarks/mujoco_versions.py --versions {' '.join(versions)} --seeds {seeds} --steps {steps}`",
        "",
        f"Machine: {cpu}, {platform.platform()}, Python {platform.python_version()}, gymnasium "
        f"{gymnasium.__version__}; {dt.date.today().isoformat()}.", "",
        f"Each row: {seeds} seeded episodes of at most {steps} steps per task, *zero* action or seeded *random* "
        "actions, the same under both versions. *first diff*: the first step (0 = the reset observation) whose "
        "observation differs in any bit, over the seeds (= the episode length when none does); *> 1e-6*: the "
        "first step whose observation differs by more than 1e-6; *max |Δobs|*: the largest observation "
        "difference within the first 1 / 10 / 100 steps; *return* and *length*: mean ± standard error over the "
        f"seeds, {a} → {b}; *Welch t*: of the returns (|t| < 2: no difference the seeds can show).", "",
        "| task | actions | bit-identical | first diff | > 1e-6 | max \\|Δobs\\| ≤1 / ≤10 / ≤100 | return | "
        "length | Welch t |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        d = r["dmax"]
        lines.append(
            f"| {r['task']} | {r['kind']} | {'yes' if r['identical'] else 'no'} | {r['first_diff']} | "
            f"{r['first_big']} | {d[1]:.2g} / {d[10]:.2g} / {d[100]:.2g} | {_mse(r['ret_a'])} → "
            f"{_mse(r['ret_b'])} | {_mse(r['len_a'], 0)} → {_mse(r['len_b'], 0)} | "
            f"{_welch(r['ret_a'], r['ret_b']):.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--versions", nargs="+", default=["4.0.1", "4.1.0"])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--record", help=argparse.SUPPRESS)  # internal: record under the imported MuJoCo
    args = p.parse_args(argv)
    if args.record:
        record(args.record, args.seeds, args.steps)
        return
    if len(args.versions) < 2:
        p.error("give at least two --versions to compare")
    data = {v: run_version(v, args.seeds, args.steps) for v in args.versions}
    text = ""
    for v in args.versions[1:]:
        text += write(compare(data[args.versions[0]], data[v], args.seeds), [args.versions[0], v], args.seeds,
                      args.steps) + "\n"
    old = RESULTS.read_text() if RESULTS.exists() else ""
    keep = old[old.index(FINDINGS):] if FINDINGS in old else ""
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text + keep)
    print(text)
    print(json.dumps({"written": str(RESULTS)}))


if __name__ == "__main__":
    main()
