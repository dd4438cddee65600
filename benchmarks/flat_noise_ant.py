"""Is "HAT beats Finetune and Scratch on the ant pair" the initial action noise? The flat baselines again, with the
composite's initial noise.

The composite policy starts with every gate at ~0.5 over 8 primitives of std 1, i.e. a composite std of 0.5; the
flat Gaussian starts at std 1 (SB3/CleanRL's log_std_init 0). On the ant goal tasks (Ant-v5's reward terms: survive
+1, control cost 0.5 * sum(a^2) over 8 actuators) unit noise costs more per step than staying alive earns and throws
the torso out of the healthy z range, so flat PPO learns to end episodes early. This script reruns the quick-scale
Finetune and Scratch arms of ``hatrl experiment comparison`` with the flat policy started at std 0.5
(``--policy-kwargs '{"log_std_init": -0.693}'``), everything else as the sweep (PPO defaults, 300k pretraining on
AntContinuousGoal, 200k on TransAntContinuousGoal, seeds 0-2), and tabulates them beside the sweep's own arms.

    python benchmarks/flat_noise_ant.py --sweep runs/quick --runs runs/flat_noise   # ~15 min, 2 jobs
    python benchmarks/flat_noise_ant.py --sweep results/quick --report-only

Writes ``benchmarks/results/flat_noise_ant.md``. Resumable: a finished run is skipped, an interrupted one resumed.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hatrl.analysis.curves import reached_budget, read_progress
from hatrl.analysis.stats import bootstrap_ci

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "flat_noise_ant.md"
SOURCE, TARGET = "hatrl/AntContinuousGoal-v0", "hatrl/TransAntContinuousGoal-v0"
LOG_STD = round(math.log(0.5), 3)
COMMON = ["--tensorboard", "false", "--quiet", "--policy-kwargs", json.dumps({"log_std_init": LOG_STD})]


def jobs(runs: Path, seeds: list[int], pre: int, tr: int) -> list[tuple[str, list[str], str | None]]:
    out = []
    for s in seeds:
        src = runs / f"pretrain-gaussian-s{s}"
        out.append((src.name, ["train", "--task", SOURCE, "--method", "gaussian", "--steps", str(pre),
                               "--seed", str(s), *COMMON, "--out", str(src)], None))
        out.append((f"finetune-s{s}", ["transfer", "--from", str(src), "--task", TARGET, "--method", "finetune",
                                       "--steps", str(tr), "--seed", str(s), "--tensorboard", "false", "--quiet",
                                       "--out", str(runs / f"finetune-s{s}")], src.name))
        out.append((f"scratch-s{s}", ["train", "--task", TARGET, "--method", "gaussian", "--steps", str(tr),
                                      "--seed", str(s), *COMMON, "--out", str(runs / f"scratch-s{s}")], None))
    return out


def run_all(a: argparse.Namespace) -> None:
    todo = jobs(a.runs, a.seeds, a.pretrain_steps, a.transfer_steps)
    a.runs.mkdir(parents=True, exist_ok=True)
    done = {name for name, _, _ in todo if reached_budget(a.runs / name)}
    pending = [j for j in todo if j[0] not in done]
    running: dict[str, subprocess.Popen] = {}
    while pending or running:
        for name, proc in list(running.items()):
            if proc.poll() is not None:
                if proc.returncode != 0:
                    raise SystemExit(f"{name} failed ({proc.returncode}); see {a.runs / (name + '.log')}")
                done.add(name)
                del running[name]
                print(f"[{time.strftime('%H:%M:%S')}] {name} done", flush=True)
        for j in [j for j in pending if j[2] is None or j[2] in done][: a.jobs - len(running)]:
            pending.remove(j)
            argv = [sys.executable, "-m", "hatrl.cli", *j[1]]
            if (a.runs / j[0] / "config.json").exists():
                argv.append("--resume")
            log = open(a.runs / (j[0] + ".log"), "a")  # noqa: SIM115 (closed with the process)
            running[j[0]] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
            print(f"[{time.strftime('%H:%M:%S')}] start {j[0]}", flush=True)
        time.sleep(2)


def final_return(run: Path) -> float:
    """As the report: mean episode return over the last 10% of the run's env steps."""
    p = read_progress(run)
    steps, ret = p["env_steps"], p["episode_return_mean"]
    keep = steps >= steps[-1] - 0.1 * steps[-1]
    return float(np.nanmean(ret[keep]))


def cell(vals: list[float]) -> str:
    if not vals:
        return "–"
    lo, hi = bootstrap_ci(np.asarray(vals))
    return f"{np.mean(vals):.1f} [{lo:.1f}, {hi:.1f}] (n={len(vals)}: {', '.join(f'{v:.0f}' for v in vals)})"


def report(a: argparse.Namespace) -> None:
    sweep = a.sweep / "runs"
    arms = {
        "HAT (sweep)": [sweep / f"transfer/TransAntContinuousGoal/hat/200k/from-AntContinuousGoal.hat.300k/seed{s}"
                        for s in a.seeds],
        "MCP (sweep)": [sweep / f"transfer/TransAntContinuousGoal/mcp/200k/from-AntContinuousGoal.mcp.300k/seed{s}"
                        for s in a.seeds],
        "Finetune, std 1 (sweep)": [sweep / "transfer/TransAntContinuousGoal/finetune/200k/"
                                    f"from-AntContinuousGoal.gaussian.300k/seed{s}" for s in a.seeds],
        "Scratch, std 1 (sweep)": [sweep / f"scratch/TransAntContinuousGoal/gaussian/200k/seed{s}" for s in a.seeds],
        "Finetune, std 0.5": [a.runs / f"finetune-s{s}" for s in a.seeds],
        "Scratch, std 0.5": [a.runs / f"scratch-s{s}" for s in a.seeds],
        "flat pretraining, std 1 (sweep)": [sweep / f"pretrain/AntContinuousGoal/gaussian/300k/seed{s}"
                                            for s in a.seeds],
        "flat pretraining, std 0.5": [a.runs / f"pretrain-gaussian-s{s}" for s in a.seeds],
    }
    lines = ["# Flat baselines with the composite's initial action noise (ant pair, quick scale)", "",
             f"`python benchmarks/flat_noise_ant.py --sweep {a.sweep} --runs {a.runs}`; {time.strftime('%Y-%m-%d')}.",
             "", "Final return = mean episode return over the last 10% of each run's env steps (as `hatrl report`); "
             "mean [95% bootstrap CI] over seeds, then each seed. Runs not finished are left out.", "",
             "| arm | final return | final episode length (mean over seeds) |", "|---|---|---|"]
    for label, runs in arms.items():
        ok = [r for r in runs if reached_budget(r)]
        vals = [final_return(r) for r in ok]
        lens = [float(read_progress(r)["episode_length_mean"][-1]) for r in ok]
        lines.append(f"| {label} | {cell(vals)} | {np.mean(lens):.0f} |" if ok else f"| {label} | – | – |")
    text = "\n".join(lines) + "\n"
    if RESULTS.exists() and "## Findings" in RESULTS.read_text():
        text += "\n## Findings" + RESULTS.read_text().split("## Findings", 1)[1]
    RESULTS.write_text(text)
    print(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", type=Path, required=True, help="the comparison sweep's --out (its runs are read)")
    ap.add_argument("--runs", type=Path, default=Path(__file__).resolve().parent.parent / "runs" / "flat_noise")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--pretrain-steps", type=int, default=300_000)
    ap.add_argument("--transfer-steps", type=int, default=200_000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--report-only", action="store_true")
    a = ap.parse_args()
    if not a.report_only:
        run_all(a)
    report(a)


if __name__ == "__main__":
    main()
