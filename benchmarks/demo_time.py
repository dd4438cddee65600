"""How long `make demo` takes, as a new user meets it: the set-up (venv, the lock's packages, hatrl) and the demo.

With ``--fresh-clone`` it clones this repository's HEAD into a temporary directory and runs ``make demo`` there,
timing ``make .venv/.installed`` (the set-up) and ``make demo`` (the transfers, evaluations, report and clips)
apart; without it, it times ``hatrl demo`` in this checkout into ``--out`` (removed first: a demo resumes, so a
second run into one directory would take seconds). Either way it then reads the demo's sweep records (every job's
wall and CPU seconds) and writes ``benchmarks/results/demo_time.md`` with the totals, the per-job table, the
machine (CPU, load before the run) and what the demo printed: the goals reached by every arm.

Run it on an otherwise idle machine: the demo's two workers take both cores of the 2-core machines this project
targets, and anything else running slows it by as much as it takes.

    python benchmarks/demo_time.py --fresh-clone        # what `git clone ... && make demo` costs
    python benchmarks/demo_time.py                      # the demo alone, in this checkout's .venv
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
NAME = "demo_time"


def _cpu() -> str:
    sys.path.insert(0, str(ROOT / "src"))
    from hatrl.runs import cpu_name

    return cpu_name()


class StepFailed(Exception):
    """A timed command exited non-zero; the message holds the end of what it printed (the log goes with the
    temporary directory)."""


def _timed(cmd: list[str], cwd: Path, log: Path) -> float:
    t0 = time.perf_counter()
    with open(log, "a") as fh:
        rc = subprocess.run(cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT,
                            env={**os.environ, "MUJOCO_GL": "egl"}).returncode
    if rc != 0:
        tail = "\n".join(log.read_text().splitlines()[-30:])
        raise StepFailed(f"`{' '.join(cmd)}` exited with status {rc} after {time.perf_counter() - t0:.0f} s; the "
                         f"end of what it printed:\n{tail}")
    return time.perf_counter() - t0


def _jobs(demo: Path) -> list[dict]:
    recs = [json.loads(f.read_text()) for f in sorted((demo / "sweep" / "jobs").glob("*.json"))]
    return sorted(recs, key=lambda r: (r["kind"], r["id"]))


def _claims(report: Path) -> list[str]:
    """The rows of the report's "The paper's claims" table (what the demo judges), or nothing."""
    try:
        text = report.read_text().split("## The paper's claims", 1)[1]
    except (OSError, IndexError):
        return []
    rows = []
    for ln in text.split("\n## ", 1)[0].splitlines():
        if ln.startswith("|"):
            rows.append(ln)
        elif rows:
            break
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fresh-clone", action="store_true", help="clone HEAD and time `make demo` there, set-up included")
    ap.add_argument("--out", default=str(HERE / ".cache" / "demo_time"), help="the demo's directory (without "
                    "--fresh-clone; removed first, so only a new path or a demo's results directory)")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    times: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="hatrl-demo-") as tmp:
        log = Path(tmp) / "demo.log"
        if args.fresh_clone:
            repo = Path(tmp) / "hatrl"
            subprocess.run(["git", "clone", "-q", str(ROOT), str(repo)], check=True)
            times["set-up (`make .venv/.installed`: venv, the lock's packages, hatrl)"] = _timed(
                ["make", ".venv/.installed"], repo, log)
            times["`make demo`"] = _timed(["make", "demo"], repo, log)
            demo = repo / "demo"
            how = "`git clone` of HEAD, then `make .venv/.installed` and `make demo` (timed apart)"
        else:
            demo = Path(args.out)
            if demo.exists() and not (demo / "experiments" / "demo.json").exists():
                print(f"demo_time: --out {demo} exists and is not a demo's results directory: it is removed "
                      "before the run, so give a new path or the default", file=sys.stderr)
                return 2
            shutil.rmtree(demo, ignore_errors=True)
            demo.parent.mkdir(parents=True, exist_ok=True)
            times["`hatrl demo`"] = _timed([sys.executable, "-m", "hatrl.cli", "demo", "--out", str(demo), "--quiet"],
                                           ROOT, log)
            how = f"`hatrl demo --out {demo}` in this checkout"
        printed = log.read_text()
        jobs = _jobs(demo)
    total = sum(times.values())
    lines = ["# `make demo`: how long it takes\n",
             f"`python benchmarks/demo_time.py{' --fresh-clone' if args.fresh_clone else ''}`: {how}; "
             f"{_cpu()}, {os.cpu_count()} cores, load average {load:.2f} before the run, "
             f"{time.strftime('%Y-%m-%d %H:%M')}.\n",
             "| phase | wall |", "|---|---:|"]
    lines += [f"| {k} | {v / 60:.1f} min |" for k, v in times.items()]
    lines += [f"| **total** | **{total / 60:.1f} min** |", ""]
    cpu = sum(r.get("cpu_s") or 0 for r in jobs)
    lines += [f"The demo's {len(jobs)} jobs on its 2 workers: {cpu / 60:.1f} CPU-minutes in all.\n",
              "| kind | job | wall s | CPU s |", "|---|---|---:|---:|"]
    lines += [f"| {r['kind']} | `{re.sub(r'/from-[^/]+', '/from-...', r['id'])}` | {r.get('wall_s') or 0:.0f} "
              f"| {r.get('cpu_s') or 0:.0f} |" for r in jobs]
    table = [ln for ln in printed.splitlines() if ln.startswith("|")]
    if table:
        lines += ["", "What the demo printed at its end (deterministic evaluation of the final policies):", ""] + table
    claims = _claims(demo / "report.md")
    if claims:
        lines += ["", "The claims table of the demo's `report.md`:", ""] + claims
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{NAME}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except StepFailed as e:
        print(f"demo_time: {e}\nnothing written to {RESULTS / (NAME + '.md')}", file=sys.stderr)
        sys.exit(1)
