"""What freezing the state normalizer with the frozen primitives does to transfer (issue 15, item 4).

While a parameter group is frozen, the engine freezes the normalization statistics of the observation keys it
reads (``--freeze-obs-norm``, default on), so a frozen primitive stays the same function of the *raw* state.
Before, the statistics kept adapting to the new task, and the "frozen" primitives drifted with them. This
benchmark transfers one pretrained composite to its target task with the freezing on and off:

* ``{method}-{on|off}-s{seed}``: ``hatrl transfer --from SOURCE --task TARGET --method M --freeze-obs-norm B``
  for ``--methods`` (``mcp``: primitives frozen throughout; ``hat``: frozen in the gating phases), ``--seeds``,
  ``--steps`` each, with the source run's PPO settings; periodic deterministic evaluations (``--eval-every``).

Runs live under ``--runs`` and are resumable (an existing run directory is continued with ``--resume``; a finished
one no-ops, a larger ``--steps`` extends it). Then (and with ``--report-only``) it writes
``benchmarks/results/frozen_normalizer.md`` and ``.csv``: per arm, the skill of the deterministic policy on the
target (the task's ``obstacles_passed`` or ``goals_reached``; mean of the last ``--last`` evaluations of each seed,
then mean and 95% bootstrap CI over seeds), its return, and how far the state statistics moved from the
source's (max over dimensions of ``|mean - mean_src| / std_src``, and the range of ``var / var_src``).

The source must have learned its skill for the comparison to say anything: the default is the first composite
that did (``cheetah-zoo-hat-norm-g1-nodr`` of ``benchmarks/calibration.py``, 9.2 walls at 1M). MLSH needs its own
sub-policies pretrained with skill, which no MLSH run has yet, so it is not among the default methods.

    python benchmarks/frozen_normalizer.py                     # the committed budget
    python benchmarks/frozen_normalizer.py --report-only       # rewrite the results from the runs
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
NAME = "frozen_normalizer"
DEFAULT_SOURCE = Path("runs/calibration/cheetah-zoo-hat-norm-g1-nodr/hat/seed0")
TARGETS = {"hatrl/HalfCheetahWall-v0": "hatrl/HalfCheetahTerrace-v0",
           "hatrl/AntContinuousGoal-v0": "hatrl/TransAntContinuousGoal-v0",
           "hatrl/WalkerTerrain-v0": "hatrl/WalkerHalfSlope-v0"}
SKILL_KEYS = ("obstacles_passed", "goals_reached")


def source_config(source: Path) -> dict:
    """The source run's config as a dict (``hatrl.runs.read_config``: a clear error when it is not a run)."""
    from hatrl.errors import HatrlError
    from hatrl.runs import read_config

    try:
        return read_config(source).to_dict()
    except HatrlError as e:
        sys.exit(f"frozen_normalizer: {e}; pass --source RUN, a finished pretraining run (e.g. from "
                 "benchmarks/calibration.py)")


def run_one(source: Path, src: dict, target: str, arm: tuple[str, bool, int], steps: int, eval_every: int,
            runs: Path) -> str:
    from hatrl.cli import config_flags

    method, freeze, seed = arm
    out = runs / f"{method}-{'on' if freeze else 'off'}-s{seed}"
    runs.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "hatrl.cli", "transfer", "--from", str(source), "--task", target, "--method", method,
           "--steps", str(steps), "--seed", str(seed), "--freeze-obs-norm", "true" if freeze else "false",
           "--eval-every", str(eval_every), "--eval-episodes", "5", "--tensorboard", "false", "--quiet",
           *config_flags({k: v for k, v in src["ppo"].items() if k != "freeze_obs_norm"}), "--out", str(out)]
    if (out / "config.json").exists():
        cmd.append("--resume")
    t0 = time.time()
    with open(runs / f"{out.name}.log", "a") as fh:
        rc = subprocess.run(cmd, stdout=fh, stderr=fh, env={**os.environ, "OMP_NUM_THREADS": "1"}).returncode
    return f"{out.name}: exit {rc} after {time.time() - t0:.0f} s"


def _state_stats(run: Path) -> dict[str, np.ndarray]:
    from hatrl.runs import load_checkpoint

    st = load_checkpoint(run)["engine"]["obs_norm"]
    st = st["state"] if "state" in st else st[next(iter(st))]
    return {k: np.asarray(st[k], dtype=float) for k in ("mean", "var")}


def _skill(ev: dict) -> tuple[str, float]:
    end = ev.get("info_at_end_mean", {})
    for k in SKILL_KEYS:
        if k in end:
            return k, float(end[k])
    return "return", float(ev["return_mean"])


def summarize(source: Path, runs: Path, last: int) -> str:
    from hatrl.analysis.stats import Summary
    from hatrl.runs import cpu_name

    ref = _state_stats(source)
    rows, by_arm = [], {}
    for d in sorted(p for p in runs.glob("*-s*") if p.is_dir() and (p / "checkpoint.pt").exists()):
        evs = [json.loads(line) for line in (d / "evals.jsonl").read_text().splitlines()] \
            if (d / "evals.jsonl").exists() else []
        if not evs:
            continue
        arm, seed = d.name.rsplit("-s", 1)
        key = _skill(evs[-1])[0]
        tail = evs[-last:]
        st = _state_stats(d)
        shift = float(np.max(np.abs(st["mean"] - ref["mean"]) / np.sqrt(ref["var"] + 1e-8)))
        ratio = st["var"] / (ref["var"] + 1e-8)
        row = {"arm": arm, "seed": int(seed), "env_steps": evs[-1]["env_steps"], "skill_key": key,
               "skill": float(np.mean([_skill(e)[1] for e in tail])),
               "return": float(np.mean([e["return_mean"] for e in tail])),
               "mean_shift_std": shift, "var_ratio_min": float(ratio.min()), "var_ratio_max": float(ratio.max())}
        rows.append(row)
        by_arm.setdefault(arm, []).append(row)
    with open(RESULTS / f"{NAME}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["arm"])
        w.writeheader()
        w.writerows(rows)
    src_cfg = source_config(source)
    lines = [
        "# Frozen primitives, frozen normalizer: what it does to transfer", "",
        f"`python benchmarks/frozen_normalizer.py` (source `{source}`: {src_cfg['task']}, method "
        f"{src_cfg['method']}, {src_cfg['total_steps']} steps; target {TARGETS.get(src_cfg['task'], '?')}). "
        f"CPU: {cpu_name()}. Skill: the deterministic policy's "
        f"`{rows[0]['skill_key'] if rows else '?'}` at episode end, mean of each seed's last {last} evaluations "
        "(5 episodes each), then mean [95% bootstrap CI] over seeds. State drift: the run's final state "
        "statistics against the source's (max over dimensions).", "",
        "| arm | seeds | env steps | skill | return | mean shift (std of source) | var / var of source |",
        "|---|---:|---:|---:|---:|---:|---|"]
    for arm, rs in sorted(by_arm.items()):
        sk = Summary.of([r["skill"] for r in rs])
        ret = Summary.of([r["return"] for r in rs])
        lines.append(f"| {arm} | {len(rs)} | {min(r['env_steps'] for r in rs)} | {sk.fmt(2)} | {ret.fmt(0)} | "
                     f"{max(r['mean_shift_std'] for r in rs):.3f} | "
                     f"{min(r['var_ratio_min'] for r in rs):.3f}-{max(r['var_ratio_max'] for r in rs):.3f} |")
    f = RESULTS / f"{NAME}.md"
    findings = ""
    if f.exists() and "## Findings" in f.read_text():
        findings = "\n" + f.read_text()[f.read_text().index("## Findings"):]
    text = "\n".join(lines) + "\n" + findings
    f.write_text(text)
    return text


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, default=DEFAULT_SOURCE, help="the pretrained run (default: %(default)s)")
    ap.add_argument("--target", default=None, help="transfer task (default: the source task's pair)")
    ap.add_argument("--methods", nargs="+", default=["mcp", "hat"], choices=["mcp", "hat", "mlsh"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--eval-every", type=int, default=50, help="updates between evaluations")
    ap.add_argument("--last", type=int, default=3, help="evaluations averaged per seed")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--runs", type=Path, default=Path("runs/frozen_normalizer"))
    ap.add_argument("--report-only", action="store_true")
    a = ap.parse_args(argv)
    src = source_config(a.source)
    if not (a.source / "checkpoint.pt").exists():
        sys.exit(f"frozen_normalizer: {a.source} has no checkpoint.pt; finish or resume its pretraining first")
    target = a.target or TARGETS.get(src["task"])
    if target is None:
        sys.exit(f"frozen_normalizer: no known transfer task for {src['task']}; pass --target")
    if a.jobs < 1 or a.steps <= 0 or a.last < 1:
        sys.exit("frozen_normalizer: --jobs, --steps and --last must be >= 1")
    if not a.report_only:
        arms = [(m, fr, s) for s in a.seeds for m in a.methods for fr in (True, False)]
        with ThreadPoolExecutor(a.jobs) as pool:
            for msg in pool.map(lambda arm: run_one(a.source, src, target, arm, a.steps, a.eval_every, a.runs),
                                arms):
                print(msg, flush=True)
    print(summarize(a.source, a.runs, a.last))


if __name__ == "__main__":
    main()
