"""Does a pretrained skill transfer? One seed of the ant comparison from sources that learned their skill.

The first transfers in hatrl from pretrainings that walk to their goals (``benchmarks/calibration.py``): the
composite with DR and UR on (``ant-zoo-hat-norm-g1-kl10``, 14.0 goals per episode on AntContinuousGoal at 1.5M)
and the flat policy (``ant-v5costs-zoo``, 15.6 at 2M), to TransAntContinuousGoal (goals behind the ant), with the
calibrated PPO of the source runs, for ``--steps`` env steps each:

* ``hat``: ``hatrl transfer --method hat`` from the composite (gating and primitives alternate, P = 5);
* ``mcp``: ``hatrl transfer --method mcp`` from the same composite (primitives frozen);
* ``finetune``: ``hatrl transfer --method finetune`` from the flat policy (every parameter trains);
* ``scratch``: ``hatrl train --method gaussian`` on the target, the flat policy's networks and PPO;
* ``hat-keep``, ``mcp-keep``: HAT's and MCP's transfers keeping the source's gating and its goal statistics
  (``--method-kwargs '{"keep_gating": true, "keep_goal_norm": true}'``) instead of the paper's fresh gating.

This previews issue 17's standard-scale comparison on one seed and its sources' budgets (HAT's source 1.5M, the
flat one 2M): it says whether the skill carries over at all, not how the methods rank (that needs the seeds and
budgets of the standard scale). Runs live under ``--runs`` and are resumable (an existing run directory is
continued; a larger ``--steps`` extends it). Then (and with ``--report-only``) it evaluates each final policy and
each source on the target (10 deterministic episodes, ``hatrl evaluate``) and writes
``benchmarks/results/transfer_preview.md`` and ``.csv``: goals reached per 1000-step episode along the transfer
(the periodic deterministic evaluations, 5 episodes) and at the end, the return and its reward terms.
``--clips`` also renders the final HAT (both gatings) and MCP policies on the target (GIFs beside the results,
for the README).

    python benchmarks/transfer_preview.py --arms hat --seeds 0        # one arm (resumable)
    python benchmarks/transfer_preview.py --report-only --clips       # the results from the runs
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
NAME = "transfer_preview"
TARGET = "hatrl/TransAntContinuousGoal-v0"
COMPOSITE_SOURCE = Path("runs/calibration/ant-zoo-hat-norm-g1-kl10/hat/seed0")
FLAT_SOURCE = Path("runs/calibration/ant-v5costs-zoo/flat/seed0")
KEEP_GATING = {"keep_gating": True, "keep_goal_norm": True}
"""The ``*-keep`` arms' transfer kwargs: the source's gating (and the goal statistics it was trained on) kept
instead of the paper's fresh one, to measure whether re-learning the steering is what the composite's transfer
pays for (the plain arms' composite source scores 0.0 goals on the target before transfer, the flat one 1.9)."""
ARMS = {"hat": ("transfer", "hat", COMPOSITE_SOURCE, {}), "mcp": ("transfer", "mcp", COMPOSITE_SOURCE, {}),
        "hat-keep": ("transfer", "hat", COMPOSITE_SOURCE, KEEP_GATING),
        "mcp-keep": ("transfer", "mcp", COMPOSITE_SOURCE, KEEP_GATING),
        "finetune": ("transfer", "finetune", FLAT_SOURCE, {}), "scratch": ("train", "gaussian", FLAT_SOURCE, {})}
"""Arm -> (hatrl command, method, the run whose PPO settings it uses and, for a transfer, its source; the
method kwargs beyond the method's defaults)."""
MARKS = (100_000, 250_000, 500_000, 1_000_000)
EVAL_EPISODES = 10


def _config(run: Path) -> dict:
    from hatrl.errors import HatrlError
    from hatrl.runs import read_config

    try:
        return read_config(run).to_dict()
    except HatrlError as e:
        sys.exit(f"transfer_preview: {e}; the sources are runs of benchmarks/calibration.py (see its README entry)")


def run_dir(runs: Path, arm: str, seed: int) -> Path:
    return runs / arm / f"seed{seed}"


def run_one(arm: str, seed: int, steps: int, eval_every: int, runs: Path) -> None:
    from hatrl.cli import config_flags

    cmd_name, method, src, method_kwargs = ARMS[arm]
    src_cfg = _config(src)
    out = run_dir(runs, arm, seed)
    cmd = [sys.executable, "-m", "hatrl.cli", cmd_name, "--task", TARGET, "--method", method, "--steps", str(steps),
           "--seed", str(seed), "--eval-every", str(eval_every), "--eval-episodes", "5", "--tensorboard", "false",
           "--quiet", *config_flags(src_cfg["ppo"]), "--n-envs", str(src_cfg.get("n_envs", 1)), "--out", str(out)]
    if cmd_name == "transfer":
        cmd[4:4] = ["--from", str(src)]
    if method_kwargs:
        cmd += ["--method-kwargs", json.dumps(method_kwargs)]
    else:
        cmd += ["--policy-kwargs", json.dumps(src_cfg["policy_kwargs"])]
    if (out / "config.json").exists():
        cmd.append("--resume")
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    r = subprocess.run(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if r.returncode:
        sys.exit(f"transfer_preview: {arm} seed {seed} failed (exit {r.returncode}): {' '.join(cmd)}")
    print(f"{arm} seed {seed}: {time.time() - t0:.0f} s", flush=True)


CLIP_ARMS = ("hat", "hat-keep", "mcp")
"""The arms ``--clips`` renders."""
CLIP = {"episodes": 1, "max_steps": 300, "width": 320, "height": 240, "max_fps": 10}
"""The clips: evaluation episode 0's first 300 steps (15 s) at 320x240, every other step drawn (10 frames per
second, still real time): ~2 MB per GIF."""


def _clip(run: Path, path: Path) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from hatrl.errors import HatrlError
    from hatrl.video import record_video

    try:
        record_video(run, path, **CLIP)
    except HatrlError as e:
        sys.exit(f"transfer_preview: rendering {run} failed: {e}")


def _evaluate(run: Path, task: str | None) -> dict:
    """``hatrl evaluate`` of ``run`` (on ``task`` if given), reusing its result when the checkpoint is older."""
    name = f"eval-{task.split('/')[-1]}.json" if task else "eval.json"
    f = run / name
    if f.exists() and f.stat().st_mtime > (run / "checkpoint.pt").stat().st_mtime:
        done = json.loads(f.read_text())
        if done.get("episodes") == EVAL_EPISODES and done.get("deterministic"):
            return done
    cmd = [sys.executable, "-m", "hatrl.cli", "evaluate", str(run), "--episodes", str(EVAL_EPISODES)]
    if task:
        cmd += ["--task", task]
    r = subprocess.run(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"transfer_preview: evaluating {run} failed: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(f.read_text())


def _curve(run: Path) -> list[tuple[int, float]]:
    f = run / "evals.jsonl"
    if not f.exists():
        return []
    rows = [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
    return [(int(e["env_steps"]), float(e["info_at_end_mean"]["goals_reached"])) for e in rows]


def _at(curve: list[tuple[int, float]], steps: int) -> float | None:
    got = [g for s, g in curve if s <= steps]
    return got[-1] if got and curve[-1][0] >= steps * 0.99 else None


def report(runs: Path, seeds: list[int], clips: bool) -> None:
    from hatrl.runs import cpu_name

    RESULTS.mkdir(exist_ok=True)
    rows, lines = [], []
    for arm, (_, _method, src, _kw) in ARMS.items():
        for seed in seeds:
            d = run_dir(runs, arm, seed)
            if not (d / "checkpoint.pt").exists():
                continue
            curve = _curve(d)
            if clips and arm in CLIP_ARMS and seed == seeds[0]:
                _clip(d, RESULTS / f"{NAME}_{arm}.gif")
            ev = _evaluate(d, None)
            terms = ev["reward_terms_mean"]
            rows.append({"arm": arm, "seed": seed, "source": "" if arm == "scratch" else str(src),
                         "env_steps": ev["env_steps_trained"],
                         **{f"goals@{m // 1000}k": _at(curve, m) for m in MARKS},
                         "goals_final": ev["info_at_end_mean"]["goals_reached"], "return": ev["return_mean"],
                         **{k.removeprefix("reward_"): v for k, v in terms.items()}})
    sources = {}
    for src in (COMPOSITE_SOURCE, FLAT_SOURCE):
        if (src / "checkpoint.pt").exists():
            ev_t, ev_s = _evaluate(src, TARGET), _evaluate(src, None)
            sources[src] = (ev_s["env_steps_trained"], ev_s["info_at_end_mean"]["goals_reached"],
                            ev_t["info_at_end_mean"]["goals_reached"])
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(RESULTS / f"{NAME}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)

    def f(v: object) -> str:
        return "–" if v is None else f"{v:.1f}" if isinstance(v, float) else str(v)

    lines += ["# Transfer preview: pretrained skills on TransAntContinuousGoal (one seed)", "",
              f"`python benchmarks/transfer_preview.py --report-only --clips` over `{runs}`; {cpu_name()}, "
              f"{time.strftime('%Y-%m-%d')}.", "",
              "Goals reached per 1000-step episode by the deterministic policy on TransAntContinuousGoal (goals "
              "behind the ant): along the transfer, the periodic evaluations (5 episodes, seeded 0); final, "
              f"`hatrl evaluate` ({EVAL_EPISODES} episodes). Reward terms: per episode, of the final evaluation.",
              "", "The sources (deterministic, 10 episodes), on their own task and on the target before any transfer:",
              "", "| source | env steps | goals on AntContinuousGoal | goals on TransAntContinuousGoal |",
              "|---|---:|---:|---:|"]
    lines += [f"| `{s}` | {n / 1e6:.2f}M | {a:.1f} | {b:.1f} |" for s, (n, a, b) in sources.items()]
    longest = max((r["env_steps"] for r in rows), default=0)
    marks = [f"goals@{m // 1000}k" for m in MARKS if m <= longest * 1.01]
    terms = [k for k in keys if k not in ("arm", "seed", "source", "env_steps", "goals_final", "return")
             and not k.startswith("goals@")]
    lines += ["", "| arm | seed | env steps | " + " | ".join(m.replace("goals@", "goals @ ") for m in marks)
              + " | goals (final) | return | " + " | ".join(terms) + " |",
              "|---|---:|---:|" + "---:|" * (len(marks) + 2 + len(terms))]
    for r in rows:
        lines.append(f"| {r['arm']} | {r['seed']} | {r['env_steps'] / 1e6:.2f}M | "
                     + " | ".join(f(r[m]) for m in marks) + f" | {r['goals_final']:.1f} | {r['return']:.0f} | "
                     + " | ".join(f(r.get(t)) for t in terms) + " |")
    gifs = [f"![{a}]({NAME}_{a}.gif)" for a in CLIP_ARMS if (RESULTS / f"{NAME}_{a}.gif").exists()]
    if gifs:
        lines += ["", f"The final policies of {', '.join(CLIP_ARMS)}, first 300 steps of evaluation episode 0 (15 s, "
                  f"real time; `hatrl.video.record_video(RUN, PATH, **{CLIP})`):", "", *gifs]
    old = (RESULTS / f"{NAME}.md").read_text() if (RESULTS / f"{NAME}.md").exists() else ""
    findings = old[old.index("## Findings"):] if "## Findings" in old else "## Findings\n\n(none yet)\n"
    (RESULTS / f"{NAME}.md").write_text("\n".join(lines) + "\n\n" + findings)
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arms", default=",".join(ARMS), help=f"comma-separated, of: {', '.join(ARMS)}")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds")
    ap.add_argument("--steps", type=int, default=500_000)
    ap.add_argument("--eval-every", type=int, default=100, help="updates between periodic evaluations")
    ap.add_argument("--runs", type=Path, default=HERE.parent / "runs" / NAME)
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--clips", action="store_true", help=f"render the final policies of {', '.join(CLIP_ARMS)} (GIFs)")
    a = ap.parse_args()
    arms = [x for x in a.arms.split(",") if x]
    bad = [x for x in arms if x not in ARMS]
    if bad:
        ap.error(f"unknown --arms {bad}; choose from {', '.join(ARMS)}")
    try:
        seeds = [int(s) for s in a.seeds.split(",") if s]
    except ValueError:
        ap.error(f"--seeds must be comma-separated integers, got {a.seeds!r}")
    if a.steps < 1 or a.eval_every < 1:
        ap.error("--steps and --eval-every must be positive")
    if not a.report_only:
        for arm in arms:
            for seed in seeds:
                run_one(arm, seed, a.steps, a.eval_every, a.runs)
    report(a.runs, seeds, a.clips)


if __name__ == "__main__":
    main()
