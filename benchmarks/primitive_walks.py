"""Do the pretrained primitives walk under a gating that knows nothing? Displacement under fixed gating weights.

A fresh gating (the paper's transfer re-initializes it) starts by mixing the primitives without regard to the
state's phase of the gait. Whether the composite then moves at all decides how long a transfer stands before it
steers. This rolls out each committed composite pretraining's primitives (its source task, AntContinuousGoal)
under **fixed** weights, the composite's deterministic mean for ``--steps`` steps: each primitive alone (one-hot
weights), ``--samples`` random ``w ~ U(0, 1)^k`` (the paper's random-weight trajectories, its Fig. 7) and the
uniform blend (a fresh gating at gain 0.01). The measure: the torso's displacement (m) and its direction.

    python benchmarks/primitive_walks.py                      # the committed ant pretrainings
    python benchmarks/primitive_walks.py --runs runs/x,runs/y --steps 300

Writes ``benchmarks/results/primitive_walks.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RUNS = ("pretrained/ant/hat", "pretrained/ant/mcp", "pretrained/ant/seed3/hat", "pretrained/ant/seed3/mcp")


def rollout(sp, w: np.ndarray, steps: int, seed: int) -> tuple[float, float, int]:
    """Displacement (m), its direction (degrees from +x) and the steps survived under fixed weights ``w``."""
    from hatrl.distributions import composite_gaussian
    from hatrl.experiments.rollouts import _xy

    pol = sp.policy
    wt = torch.tensor(w[None], dtype=torch.float32)
    env = sp.make_env()
    try:
        raw, _ = env.reset(seed=seed)
        start, n = _xy(env), 0
        with torch.no_grad():
            for _ in range(steps):
                s = sp.tensor_obs(raw)[pol.state_key]
                mu, log_std = pol.primitive_params(s.flatten(1))
                mean, _ = composite_gaussian(mu, log_std, wt, pol.composite_log_std_max)
                raw, _, term, trunc, _ = env.step(np.clip(mean.numpy()[0], sp.low, sp.high))
                n += 1
                if term or trunc:
                    break
        d = np.subtract(_xy(env), start)
    finally:
        env.close()
    return float(np.linalg.norm(d)), float(np.degrees(np.arctan2(d[1], d[0]))), n


def measure(run: str, steps: int, samples: int) -> dict:
    from hatrl.experiments.rollouts import SavedPolicy

    sp = SavedPolicy(ROOT / run)
    k = sp.policy.n_primitives
    rng = np.random.default_rng(0)
    one_hot = [rollout(sp, np.eye(k)[i] * 0.999 + 0.001, steps, i) for i in range(k)]
    rand = [rollout(sp, rng.uniform(0.0, 1.0, k), steps, 100 + i) for i in range(samples)]
    uniform = rollout(sp, np.full(k, 0.5), steps, 200)
    return {"run": run, "method": sp.cfg.method, "one_hot": one_hot, "random": rand, "uniform": uniform}


def _cpu() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} cores"
    return f"{os.cpu_count()} cores"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default=",".join(RUNS), help="comma-separated composite (hat/mcp) run directories")
    ap.add_argument("--steps", type=int, default=300, help="steps per rollout (15 s of simulated time at 300)")
    ap.add_argument("--samples", type=int, default=8, help="random weight vectors per run")
    a = ap.parse_args(argv)
    from hatrl.threads import limit_threads

    limit_threads(1)
    rows = [measure(r, a.steps, a.samples) for r in a.runs.split(",")]

    def cell(ms: list[tuple[float, float, int]]) -> str:
        d = [m[0] for m in ms]
        return f"{np.median(d):.1f} ({min(d):.1f}-{max(d):.1f})"

    lines = ["| run | method | each primitive alone: median (range) | random w ~ U(0,1)^k: median (range) | "
             "uniform blend | fell |", "|---|---|---:|---:|---:|---:|"]
    for r in rows:
        fell = sum(m[2] < a.steps for m in [*r["one_hot"], *r["random"], r["uniform"]])
        lines.append(f"| `{r['run']}` | {r['method']} | {cell(r['one_hot'])} | {cell(r['random'])} | "
                     f"{r['uniform'][0]:.1f} | {fell} of {len(r['one_hot']) + len(r['random']) + 1} |")
    detail = []
    for r in rows:
        detail.append(f"- `{r['run']}`: alone " + ", ".join(f"{d:.1f} m at {t:.0f}°" for d, t, _ in r["one_hot"])
                      + "; random " + ", ".join(f"{d:.1f} m at {t:.0f}°" for d, t, _ in r["random"]))
    text = (f"# Do the primitives walk under fixed gating weights?\n\nWritten by `benchmarks/primitive_walks.py` "
            f"({dt.date.today()}, {_cpu()}): torso displacement in metres after {a.steps} steps "
            f"({a.steps * 0.05:.0f} s) of the composite's deterministic mean under fixed weights, on the source "
            f"task (AntContinuousGoal). For scale: the flat policy walks ~5 m to a goal in ~50-100 steps.\n\n"
            + "\n".join(lines) + "\n\n" + "\n".join(detail) + "\n")
    (HERE / "results" / "primitive_walks.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
