"""First pretrain -> transfer benchmark: HAT beside MCP transfer and Scratch, AntContinuousGoal -> TransAnt...

Runs (each a ``hatrl`` CLI subprocess, ``--jobs`` at a time, under ``--runs``; resumable: a run directory that
exists is continued with ``--resume``, which no-ops on a finished run):

* ``pretrain/hat-{arch}-s{seed}`` for every ``--archs`` entry (``ARCHS``: the network sizes compared, written out
  in ``--policy-kwargs``; ``mcpsize`` is MCP's): ``hatrl train --task hatrl/AntContinuousGoal-v0 --method hat``,
  ``--arch-seeds`` seeds each: the architecture comparison behind the default sizes;
* ``pretrain/{hat,mcp}-{default}-s{seed}``: the same with the default sizes
  (``hatrl.policies.composite_config.DEFAULT_SIZES``, the ``ARCHS`` entry equal to them), ``--seeds``: the
  transfer sources;
* ``transfer/hat-s{seed}``: ``hatrl transfer --from pretrain/hat-{default}-s{seed} --method hat`` (alternating
  gating / primitives every ``period`` updates, the method's default);
* ``transfer/mcp-s{seed}``: ``hatrl transfer --from pretrain/mcp-{default}-s{seed} --method mcp`` (primitives
  frozen);
* ``transfer/scratch-s{seed}``: ``hatrl train --task hatrl/TransAntContinuousGoal-v0 --method gaussian``;
* ``transfer/hat-keepcritic-s{seed}``, ``transfer/hat-keepgoalnorm-s{seed}``: HAT transfer with
  ``{"keep_critic": true}`` / ``{"keep_goal_norm": true}`` (``--extra-seeds``), the measurement of the critic
  and normalizer decisions (``hatrl.methods.hat``).

Then (and with ``--report-only``, without training) it reads the runs' progress.csv files and writes
``benchmarks/results/hat_transfer_ant.md`` (final returns: mean of the last ``--window`` updates' training return,
mean and spread over seeds; the pretraining comparison at equal env steps; the per-update wall time of each
run) and ``hat_transfer_ant.png`` (EMA-smoothed return vs env steps, band = min-max over seeds). A "## Findings"
section already in the results file is kept.

    python benchmarks/hat_transfer_ant.py                 # the committed budget (see the results file)
    python benchmarks/hat_transfer_ant.py --only transfer/scratch   # just some runs
    python benchmarks/hat_transfer_ant.py --report-only   # rewrite the results from the runs
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hatrl.analysis.curves import aligned_curves, reached_budget, read_progress
from hatrl.policies.composite_config import DEFAULT_SIZES, MCP_SIZES

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
PRETRAIN_TASK = "hatrl/AntContinuousGoal-v0"
TRANSFER_TASK = "hatrl/TransAntContinuousGoal-v0"
COMMON = ["--tensorboard", "false", "--quiet"]
#: The network sizes compared in hat pretraining (primitives: shared trunk, linear branches; gating: one MLP on
#: (s, g); "mcpsize": MCP's own architecture). The one equal to DEFAULT_SIZES provides the transfer sources.
ARCHS: dict[str, dict] = {
    "w64": {"primitive_trunk": (64, 64), "primitive_branch": (), "gating_state_hidden": (),
            "gating_goal_hidden": (), "gating_hidden": (64, 64)},
    "w128": {"primitive_trunk": (128, 128), "primitive_branch": (), "gating_state_hidden": (),
             "gating_goal_hidden": (), "gating_hidden": (128, 128)},
    "w256": {"primitive_trunk": (256, 256), "primitive_branch": (), "gating_state_hidden": (),
             "gating_goal_hidden": (), "gating_hidden": (256, 256)},
    "mcpsize": dict(MCP_SIZES),
}
DEFAULT_ARCH = next(name for name, sizes in ARCHS.items() if sizes == dict(DEFAULT_SIZES))
FINDINGS = "## Findings"


@dataclass
class Job:
    name: str  # run directory relative to --runs
    argv: list[str]  # hatrl subcommand and its arguments, without --out / --resume
    needs: list[str] = field(default_factory=list)  # jobs that must finish first


def _kw(d: dict) -> str:
    return json.dumps({k: list(v) if isinstance(v, tuple) else v for k, v in d.items()})


def plan(a: argparse.Namespace) -> list[Job]:
    def pretrain(method: str, arch: str, s: int) -> Job:
        return Job(f"pretrain/{method}-{arch}-s{s}", ["train", "--task", PRETRAIN_TASK, "--method", method,
                                                      "--steps", str(a.pretrain_steps), "--seed", str(s),
                                                      "--policy-kwargs", _kw(ARCHS[arch])])

    def transfer(name: str, method: str, s: int, kw: dict | None = None) -> Job:
        src = f"pretrain/{method}-{DEFAULT_ARCH}-s{s}"
        extra = ["--method-kwargs", json.dumps(kw)] if kw else []
        return Job(f"transfer/{name}-s{s}", ["transfer", "--from", str(a.runs / src), "--task", TRANSFER_TASK,
                                             "--method", method, "--steps", str(a.transfer_steps), "--seed", str(s),
                                             *extra], [src])

    jobs = [pretrain(m, DEFAULT_ARCH, s) for s in a.seeds for m in ("hat", "mcp")]
    jobs += [pretrain("hat", arch, s) for arch in a.archs for s in range(a.arch_seeds)
             if f"pretrain/hat-{arch}-s{s}" not in {j.name for j in jobs}]
    for s in a.seeds:
        jobs += [transfer("hat", "hat", s), transfer("mcp", "mcp", s),
                 Job(f"transfer/scratch-s{s}", ["train", "--task", TRANSFER_TASK, "--method", "gaussian", "--steps",
                                                str(a.transfer_steps), "--seed", str(s)])]
    for s in a.seeds[:a.extra_seeds]:
        jobs += [transfer("hat-keepcritic", "hat", s, {"keep_critic": True}),
                 transfer("hat-keepgoalnorm", "hat", s, {"keep_goal_norm": True})]
    if a.only:
        jobs = [j for j in jobs if any(j.name.startswith(p) for p in a.only)]
        for j in jobs:  # dependencies outside the selection must be finished already
            j.needs = [n for n in j.needs if n in {k.name for k in jobs}]
    return jobs


def run_all(jobs: list[Job], a: argparse.Namespace) -> None:
    """Run the jobs ``a.jobs`` at a time in dependency order (pretrainings first)."""
    done: set[str] = set()
    failed: set[str] = set()
    running: dict[str, tuple[subprocess.Popen, object]] = {}
    pending = list(jobs)
    logs = a.runs / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    while pending or running:
        for name, (proc, log) in list(running.items()):
            if proc.poll() is not None:
                log.close()
                (done if proc.returncode == 0 else failed).add(name)
                print(f"[{time.strftime('%H:%M:%S')}] {name}: exit {proc.returncode}", flush=True)
                del running[name]
        ready = [j for j in pending if all(n in done for n in j.needs)]
        blocked = [j for j in pending if any(n in failed for n in j.needs)]
        for j in blocked:
            print(f"{j.name}: skipped, {', '.join(n for n in j.needs if n in failed)} failed", flush=True)
            pending.remove(j)
            failed.add(j.name)
        while ready and len(running) < a.jobs:
            j = ready.pop(0)
            pending.remove(j)
            out = a.runs / j.name
            if reached_budget(out):  # (an older run's checkpoint may not load in this version; its results still do)
                done.add(j.name)
                print(f"[{time.strftime('%H:%M:%S')}] {j.name}: already finished", flush=True)
                continue
            argv = [sys.executable, "-m", "hatrl.cli", *j.argv, *COMMON, "--out", str(out)]
            if (out / "config.json").exists():
                argv.append("--resume")
            log = open(logs / (j.name.replace("/", "_") + ".log"), "a")
            print(f"[{time.strftime('%H:%M:%S')}] start {j.name}", flush=True)
            running[j.name] = (subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                                env={**os.environ, "OMP_NUM_THREADS": "1"}), log)
        time.sleep(2)
    if failed:
        raise SystemExit(f"failed: {sorted(failed)} (logs in {logs})")


# ----------------------------------------------------------------------------------------------- report

def _curve(run: Path) -> tuple[np.ndarray, np.ndarray] | None:
    if not (run / "progress.csv").exists():
        return None
    p = read_progress(run)
    return p["env_steps"], p["episode_return_mean"]


def _final(run: Path, window: int) -> float:
    p = read_progress(run)
    y = p["episode_return_mean"]
    return float(np.nanmean(y[-window:]))


def _at(run: Path, steps: float, window: int) -> float:
    """Mean training return of the ``window`` updates ending at ``steps`` env steps."""
    p = read_progress(run)
    idx = int(np.searchsorted(p["env_steps"], steps, side="right"))
    return float(np.nanmean(p["episode_return_mean"][max(idx - window, 0):idx]))


def _stats(vals: list[float]) -> str:
    v = np.asarray(vals)
    if v.size == 1:
        return f"{v[0]:.0f}"
    return f"{v.mean():.0f} ± {(v.max() - v.min()) / 2:.0f}"


def _wall_per_update(run: Path) -> float:
    p = read_progress(run)
    return float(np.median(p["rollout_s"] + p["update_s"]))


def _group(a: argparse.Namespace, prefix: str, seeds) -> list[Path]:
    return [a.runs / f"{prefix}-s{s}" for s in seeds if (a.runs / f"{prefix}-s{s}" / "progress.csv").exists()]


def report(a: argparse.Namespace, wall_s: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = DEFAULT_ARCH
    groups = {
        "pretrain": [(f"hat ({d}, default)", f"pretrain/hat-{d}", a.seeds),
                     (f"mcp ({d}, default)", f"pretrain/mcp-{d}", a.seeds)]
                    + [(f"hat ({arch})", f"pretrain/hat-{arch}", range(a.arch_seeds)) for arch in a.archs
                       if arch != d],
        "transfer": [("HAT", "transfer/hat", a.seeds), ("MCP", "transfer/mcp", a.seeds),
                     ("Scratch", "transfer/scratch", a.seeds),
                     ("HAT, keep_critic", "transfer/hat-keepcritic", a.seeds[:a.extra_seeds]),
                     ("HAT, keep_goal_norm", "transfer/hat-keepgoalnorm", a.seeds[:a.extra_seeds])],
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    tables: dict[str, list[str]] = {}
    for ax, (panel, entries) in zip(axes, groups.items(), strict=True):
        rows = []
        for label, prefix, seeds in entries:
            runs = _group(a, prefix, seeds)
            if not runs:
                continue
            grid, Y = aligned_curves([c for r in runs if (c := _curve(r)) is not None], smoothing=0.1)
            if grid.size:
                dashed = "keep" in label or (panel == "pretrain" and "default" not in label)
                (line,) = ax.plot(grid, Y.mean(0), label=f"{label} ({len(runs)} seed{'s' * (len(runs) > 1)})",
                                  linestyle="--" if dashed else "-")
                if len(runs) > 1:
                    ax.fill_between(grid, Y.min(0), Y.max(0), color=line.get_color(), alpha=0.2)
            finals = [_final(r, a.window) for r in runs]
            steps = [int(read_progress(r)["env_steps"][-1]) for r in runs]
            wall = np.median([_wall_per_update(r) for r in runs])
            rows.append(f"| {label} | {len(runs)} | {min(steps)} | **{_stats(finals)}** | "
                        f"{', '.join(f'{f:.0f}' for f in finals)} | {wall:.0f} |")
        ax.set_title({"pretrain": f"pretraining on {PRETRAIN_TASK.split('/')[1]}",
                      "transfer": f"transfer to {TRANSFER_TASK.split('/')[1]}"}[panel])
        ax.set_xlabel("environment steps")
        ax.set_ylabel("training episode return (EMA 0.1)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        tables[panel] = rows
    fig.tight_layout()
    png = RESULTS / "hat_transfer_ant.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)

    head = ("| runs | seeds | env steps | final return (mean ± half-range) | per seed | wall s / update (median) |\n"
            "|---|---|---|---|---|---|")
    arch = []
    arms = {name: _group(a, f"pretrain/hat-{name}", range(a.arch_seeds)) for name in a.archs}
    arms = {name: runs for name, runs in arms.items() if runs}
    if arms:
        last = min(int(read_progress(r)["env_steps"][-1]) for runs in arms.values() for r in runs)
        points = [p for p in (50_000, 100_000, 150_000, 200_000, 250_000, 300_000, 400_000, 500_000) if p <= last]
        arch.append("| sizes (hat pretraining) | seeds | " + " | ".join(f"{p // 1000}k" for p in points)
                    + " | area under the curve / MCP sizes' | wall s / update |")
        arch.append("|---|---|" + "---|" * len(points) + "---|---|")
        def mean_return(run: Path) -> float:  # over the env steps every arm has covered: an area under the curve
            p = read_progress(run)
            return float(np.nanmean(p["episode_return_mean"][p["env_steps"] <= last]))

        auc = {name: np.mean([mean_return(r) for r in runs]) for name, runs in arms.items()}
        for name, runs in arms.items():
            label = f"{name} (default)" if name == DEFAULT_ARCH else name
            rel = f"{auc[name] / auc['mcpsize']:.2f}" if "mcpsize" in auc else "-"
            wall = np.median([_wall_per_update(r) for r in runs])
            arch.append(f"| {label} | {len(runs)} | " + " | ".join(_stats([_at(r, p, a.window) for r in runs])
                                                           for p in points) + f" | {rel} | {wall:.0f} |")
        arch += ["", "Sizes: " + "; ".join(f"`{name}` {_kw(ARCHS[name])}" for name in arms) + "."]
    cmd = (f"python benchmarks/hat_transfer_ant.py --pretrain-steps {a.pretrain_steps} --transfer-steps "
           f"{a.transfer_steps} --seeds {' '.join(map(str, a.seeds))} --archs {' '.join(a.archs)} --arch-seeds "
           f"{a.arch_seeds} --extra-seeds {a.extra_seeds} --jobs {a.jobs} --runs {a.runs}")
    wall = f"{wall_s / 3600:.2f} h wall for this invocation" if wall_s else "report only (runs trained earlier)"
    text = f"""# First pretrain -> transfer: HAT, MCP and Scratch on AntContinuousGoal -> TransAntContinuousGoal

`{cmd}`

{platform.platform()}, {os.cpu_count()} cores shared with other work; {time.strftime('%Y-%m-%d')}; {wall}.
Budget: pretraining {a.pretrain_steps} env steps, transfer {a.transfer_steps} env steps, seeds
{', '.join(map(str, a.seeds))}. PPO: the engine's defaults (2048 steps per update, 10 epochs, minibatch 64,
lr 3e-4), 1 env, 1 torch thread; HAT pretraining alpha = beta = 0.01, kl_max 2; HAT transfer period 5 updates.
Final return = mean training (stochastic-policy) return of the last {a.window} updates, each the mean of the
last 10 episodes; spread = half the range over seeds.

![curves](hat_transfer_ant.png)

## Transfer to {TRANSFER_TASK}

{head}
{chr(10).join(tables.get('transfer', []))}

## Pretraining on {PRETRAIN_TASK}

{head}
{chr(10).join(tables.get('pretrain', []))}

### Network sizes (hat pretraining; training return at equal env steps, mean of the {a.window} updates ending
there, mean ± half-range over seeds)

{chr(10).join(arch) if arch else '(not run)'}
"""
    out = RESULTS / "hat_transfer_ant.md"
    if out.exists() and FINDINGS in out.read_text():  # hand-written findings survive a rerun of the report
        text += "\n" + FINDINGS + out.read_text().split(FINDINGS, 1)[1]
    out.write_text(text)
    print(text)
    print(f"wrote {out} and {png}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=Path, default=Path(__file__).resolve().parent.parent / "runs" / "hat_bench")
    ap.add_argument("--pretrain-steps", type=int, default=300_000)
    ap.add_argument("--transfer-steps", type=int, default=150_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--archs", nargs="*", default=list(ARCHS), choices=list(ARCHS),
                    help="network sizes compared in hat pretraining")
    ap.add_argument("--arch-seeds", type=int, default=2, help="seeds of each --archs pretraining (0: skip)")
    ap.add_argument("--only", nargs="*", help="run only the jobs whose names start with these prefixes")
    ap.add_argument("--extra-seeds", type=int, default=1, help="seeds of the keep_critic/keep_goal_norm runs")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--window", type=int, default=5)
    ap.add_argument("--report-only", action="store_true")
    a = ap.parse_args()
    t0 = time.perf_counter()
    if not a.report_only:
        run_all(plan(a), a)
    report(a, None if a.report_only else time.perf_counter() - t0)


if __name__ == "__main__":
    main()
