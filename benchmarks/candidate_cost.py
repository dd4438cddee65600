"""What does an env step of training cost under each of the cost study's candidates, against its phase's base,
measured side by side in one run? The CPU half of ``cost_study.py``'s question, in minutes instead of CPU-hours.

``cost_study.py`` judges a candidate by its skill curve (CPU-hours of training per candidate and seed); whether a
candidate can reach issue 39's target at all (HAT's pretraining and transfer, and the flat policy, at no more than
**half** today's CPU-seconds per env step) is a matter of its cost per env step alone, which this script measures
for every candidate of every phase in a few minutes, so that the learning screen is spent on the candidates that
can pay for themselves.

Per phase (``flat``, ``hat-pretrain``, ``hat-transfer``: :data:`cost_study.PHASES`), one engine per candidate is
built from the very config its study run trains with (:func:`cost_study.resolved`, then
:func:`hatrl.train.build`, one torch and BLAS thread); a pretraining loads the phase's committed run's trained
parameters and normalizer where the candidate's networks have their shapes (so the ant walks and its episodes end
as in training; ``k4``'s networks, of other shapes, start from their initialization with a fresh normalizer, said
in the table), a transfer starts
from its committed source as ``hatrl transfer`` does (:func:`hatrl.transfer.init_transfer`). The engines
alternate in one process: one PPO update each (rollout, then the update's epochs of minibatch steps; every
candidate keeps the 512-sample batch), in a rotating order, ``--rounds`` times after a warm-up update. Cost per env
step = (rollout + update) in this thread's CPU time (``time.thread_time``: the envs, the policy and the optimizer
all run in it; another process on a shared machine does not count). The figure of merit is a candidate's cost over
its phase's base, taken per round (the two ran within seconds of each other, under the same load) and reported as
the median over rounds with its min-max. A HAT transfer alternates gating-only and primitives-only updates
(period 5): ``--rounds`` of at least 10 cover both halves.

    python benchmarks/candidate_cost.py                          # every phase, ~10 min on a loaded 2-core machine
    python benchmarks/candidate_cost.py --phases flat --rounds 3 --no-write   # a quick look
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # run as a script, benchmarks/ is on the path already; imported by a test, not
    sys.path.insert(0, str(HERE))
import cost_study as cs  # noqa: E402  (the candidates and the configs their runs train with)
from method_cost import one_update  # noqa: E402  (one timed PPO update)
from rollout_cost import write_keeping_findings  # noqa: E402

ROOT = HERE.parent
RESULTS = ROOT / "benchmarks" / "results" / "candidate_cost.md"
TARGET = 0.5
"""Issue 39's target: at most half the base's CPU-seconds per env step."""


def candidates(phases: list[str], only: list[str] | None) -> list[cs.Candidate]:
    """The phases' candidates in the study's order (``base`` always first in each phase)."""
    out = []
    for ph in phases:
        names = [c.name for (p, _), c in cs.CANDIDATES.items() if p == ph]
        keep = [n for n in names if only is None or n in only or n == "base"]
        out += [cs.CANDIDATES[ph, n] for n in keep]
    return out


def make_engine(c: cs.Candidate, seed: int):
    """``(engine, envs, start)`` for candidate ``c``: its study run's engine, reset, its parameters as the study's
    run would hold them mid-training (``start`` says which: ``trained``, ``source`` or ``initial``)."""
    from hatrl.runs import load_checkpoint
    from hatrl.train import build
    from hatrl.transfer import init_transfer

    cfg = cs.resolved(c, seed)
    engine, envs = build(cfg, full_info=False)
    if cfg.init_from is not None:
        init_transfer(cfg, engine)
        start = "source"
    engine.reset(seed)
    if cfg.init_from is None:
        st = load_checkpoint(ROOT / cs.PHASES[c.phase].base_run)["engine"]
        mine = engine.policy.state_dict()
        # all or nothing: torch copies the matching tensors before it refuses the others
        if set(mine) == set(st["policy"]) and all(v.shape == st["policy"][k].shape for k, v in mine.items()):
            engine.policy.load_state_dict(st["policy"])
            engine.obs_norm.load_state_dict(st["obs_norm"])
            start = "trained"
        else:  # other networks (k4): the initialization, and a fresh normalizer
            start = "initial"
    return engine, envs, start


def measure(cands: list[cs.Candidate], rounds: int, seed: int) -> tuple[dict[str, list[list[float]]], dict[str, str]]:
    """Per ``phase/candidate``: per-round ``[rollout, update]`` µs per env step; and each one's start."""
    from hatrl.threads import limit_threads

    limit_threads(1)
    engines, starts = {}, {}
    for c in cands:
        key = f"{c.phase}/{c.name}"
        e, envs, starts[key] = make_engine(c, seed)
        engines[key] = (e, envs)
        one_update(e)  # warm-up (allocator, first-call paths), not timed
    out: dict[str, list[list[float]]] = {k: [] for k in engines}
    keys = list(engines)
    for r in range(rounds):
        for key in keys[r % len(keys):] + keys[:r % len(keys)]:
            ro, up, n = one_update(engines[key][0])
            out[key].append([1e6 * ro / n, 1e6 * up / n])
        print(f"round {r + 1}/{rounds} done", flush=True)
    for _, envs in engines.values():
        envs.close()
    return out, starts


def summarize(res: dict[str, list[list[float]]]) -> dict[str, dict[str, list[float]]]:
    """Per ``phase/candidate``: per-round ``rollout``, ``update``, ``total`` and ``ratio`` (total over its phase's
    base's total in the same round)."""
    out = {k: {"rollout": [v[0] for v in vals], "update": [v[1] for v in vals],
               "total": [v[0] + v[1] for v in vals]} for k, vals in res.items()}
    for key, row in out.items():
        base = out[key.split("/")[0] + "/base"]["total"]
        row["ratio"] = [t / b for t, b in zip(row["total"], base, strict=True)]
    return out


def report(per: dict[str, dict[str, list[float]]], starts: dict[str, str], argv: list[str], load0: float,
           wall: float, rounds: int) -> str:
    import mujoco
    import numpy as np
    import torch

    from hatrl.runs import cpu_name

    med = statistics.median
    lines = [
        "# Training cost per env step of the cost study's candidates, against each phase's base", "",
        f"`{' '.join(['python', 'benchmarks/candidate_cost.py', *argv])}`", "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores, shared (load average {load0:.1f} at the start); Python "
        f"{platform.python_version()}, torch {torch.__version__} (1 thread), numpy {np.__version__}, mujoco "
        f"{mujoco.__version__}; {time.strftime('%Y-%m-%d')}; {wall:.0f} s wall. This thread's CPU time, µs per env "
        f"step, median over {rounds} updates of 512 env steps per candidate (one engine each, in one process, "
        f"rotating); the ratio to the phase's base is taken per round. Target (issue 39): at most **{TARGET}x** "
        f"the base. The candidates and their overrides: [`cost_study.md`](cost_study.md); whether each learns as "
        f"much per env step is that study's verdict, not this page's.", "",
        "| phase | candidate | starts from | rollout | update | total | / base (median) | min-max | "
        "can reach half |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, v in per.items():
        phase, name = key.split("/")
        r = med(v["ratio"])
        lines.append(f"| {phase} | {name} | {starts[key]} | {med(v['rollout']):.0f} | {med(v['update']):.0f} | "
                     f"{med(v['total']):.0f} | **{r:.2f}x** | {min(v['ratio']):.2f}-{max(v['ratio']):.2f} | "
                     f"{'yes' if r <= TARGET else 'no'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--phases", default=",".join(cs.PHASES), help=f"comma-separated, of {', '.join(cs.PHASES)}")
    ap.add_argument("--only", help="comma-separated candidate names (the base is always measured)")
    ap.add_argument("--rounds", type=int, default=10, help="timed updates per candidate (rotating order)")
    ap.add_argument("--seed", type=int, default=cs.TUNING_SEEDS[0])
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)
    phases = list(dict.fromkeys(p for p in args.phases.split(",") if p))
    bad = [p for p in phases if p not in cs.PHASES]
    if bad or not phases:
        ap.error(f"--phases {args.phases!r}: unknown {bad or 'none given'}; choose from {', '.join(cs.PHASES)}")
    only = [n for n in args.only.split(",") if n] if args.only else None
    known = {c.name for (p, _), c in cs.CANDIDATES.items() if p in phases}
    if only is not None and (unknown := sorted(set(only) - known)):
        ap.error(f"--only: unknown candidate(s) {', '.join(unknown)} of the phases {', '.join(phases)}; "
                 f"`python benchmarks/cost_study.py --list` lists them")
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    cands = candidates(phases, only)
    for c in cands:
        cs.check(c)
    for ph in {c.phase for c in cands}:
        missing = [s for s in (cs.PHASES[ph].base_run, *cs.PHASES[ph].sources) if not (ROOT / s).is_dir()]
        if missing:
            ap.error(f"phase {ph}: the committed run(s) {', '.join(missing)} are missing (a clone of the repository "
                     f"has them under pretrained/)")
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    res, starts = measure(cands, args.rounds, args.seed)
    text = report(summarize(res), starts, argv, load0, time.perf_counter() - t0, args.rounds)
    print(text)
    if not args.no_write:
        write_keeping_findings(RESULTS, text)


if __name__ == "__main__":
    main()
