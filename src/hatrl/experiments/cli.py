"""``hatrl experiment``, ``hatrl report`` and ``hatrl export`` (added to the ``hatrl`` parser by
:func:`add_parsers`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hatrl.errors import ConfigError


def _csv(s: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in s.split(",") if x.strip())


def _cmd_experiment(args: argparse.Namespace) -> int:
    from hatrl.experiments.suite import run_experiments

    if args.seeds is not None and args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {args.seeds}")
    only = None
    if args.only_seeds is not None:
        try:
            only = tuple(int(x) for x in _csv(args.only_seeds))
        except ValueError:
            only = ()
        if not only:
            raise ConfigError(f"--only-seeds {args.only_seeds!r}: give seed numbers, comma-separated, e.g. 3,4")
    phases = None
    if args.only_phases is not None:
        phases = _csv(args.only_phases)
        if not phases:
            raise ConfigError(f"--only-phases {args.only_phases!r}: give phases (pretrain, transfer, scratch), "
                              "comma-separated, e.g. pretrain")
    if args.retries < 0:
        raise ConfigError(f"--retries must be >= 0, got {args.retries}")
    if args.out is None and not args.dry_run:
        raise ConfigError("--out DIR is required: the results directory the sweep writes (shared by experiments: "
                          "equal jobs run once); only --dry-run goes without one")
    res = run_experiments(args.name, args.scale, args.out, seeds=args.seeds, workers=args.workers,
                          backend=args.backend, address=args.address, retries=args.retries,
                          methods=args.methods, tasks=args.tasks, dry_run=args.dry_run, quiet=args.quiet,
                          report=not args.no_report, pretrained=args.pretrained, only_seeds=only,
                          only_phases=phases, pack_pretrainings=args.pack_pretrainings,
                          export_to=args.export_to)
    if res is None:
        return 0
    return 130 if res.interrupted else (0 if res.ok else 1)


def _cmd_report(args: argparse.Namespace) -> int:
    from hatrl.analysis.clips import CLIP_SIZE, CLIP_STEPS
    from hatrl.analysis.report import write_report

    if not args.clips and (args.clip_steps is not None or args.clip_size is not None):
        raise ConfigError("--clip-steps and --clip-size are the settings of --clips: add --clips")
    size = CLIP_SIZE
    if args.clip_size is not None:
        try:
            w, h = (int(v) for v in args.clip_size.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--clip-size {args.clip_size!r}: give WIDTHxHEIGHT in pixels, e.g. 240x180") from None
        size = (w, h)
    path = write_report(Path(args.dir), clips=args.clips, clip_size=size,
                        clip_steps=CLIP_STEPS if args.clip_steps is None else args.clip_steps,
                        log=None if args.quiet else lambda line: print(line, flush=True))
    print(f"report: {path}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from hatrl.experiments.suite import export_results

    n, size, unfinished = export_results(args.dir, args.dest)
    print(f"exported {n} files ({size / 1e6:.1f} MB) to {args.dest}")
    if unfinished:
        print(f"left out {len(unfinished)} jobs a sweep started and has not finished (running, interrupted or "
              f"failed; export again once they are done):")
        for jid in unfinished:
            print(f"  {jid}")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``experiment`` and ``report`` to the ``hatrl`` subcommands."""
    from hatrl.analysis.clips import CLIP_SIZE, CLIP_STEPS
    from hatrl.experiments.scales import SCALES
    from hatrl.experiments.specs import EXPERIMENTS

    names = ", ".join([*EXPERIMENTS, "all"])
    e = sub.add_parser(
        "experiment", help="run one of the paper's experiments (a resumable sweep)",
        description="Run an experiment of the paper as a sweep of jobs (pretrainings shared by the transfers that "
        "need them). Rerunning the same command skips finished jobs and resumes interrupted ones. Exit status 0 "
        f"when every job finished, 1 otherwise. Experiments: {names}.")
    e.add_argument("name", metavar="NAME", help=f"the experiment: {names}")
    e.add_argument("--scale", default="quick", help=f"{' or '.join(SCALES)} (default: quick)")
    e.add_argument("--out", default=None, help="results directory (shared by experiments: equal jobs run once); "
                   "required but for --dry-run")
    e.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the scale's)")
    e.add_argument("--only-seeds", default=None, metavar="S[,S...]",
                   help="run only these seeds' jobs (and the jobs they need); the manifests and the report still "
                   "cover every seed: split one sweep's seeds across machines or sessions, then `hatrl export` "
                   "each into one directory")
    e.add_argument("--only-phases", default=None, metavar="P[,P...]",
                   help="run only these phases' jobs (pretrain, transfer, scratch; a rollout goes with the run it "
                   "rolls out) and the jobs they need, e.g. `--only-phases pretrain` to train and pack the "
                   "pretrainings before any transfer starts; the manifests and the report still cover everything")
    e.add_argument("--workers", type=int, default=None,
                   help="jobs at once (default: local: CPU count; ray: the cluster's CPUs)")
    e.add_argument("--backend", default="local", help="local (worker processes, default) or ray")
    e.add_argument("--address", default=None, help="ray: auto (join this machine's cluster) or ray://HOST:PORT; "
                   "omitted: a local Ray instance")
    e.add_argument("--retries", type=int, default=1, help="extra attempts of a failing job (default: 1)")
    e.add_argument("--methods", type=_csv, default=None, help="only these methods, comma-separated "
                   "(hat, mcp, finetune, scratch, option-critic, mlsh; in the comparison also our variant "
                   "hat-keep: HAT keeping the source's gating; hat-uniform: HAT's fresh gates started uniform; "
                   "finetune-base: Finetune at the pretraining's PPO)")
    e.add_argument("--tasks", type=_csv, default=None, help="only arms on these tasks, comma-separated")
    e.add_argument("--dry-run", action="store_true",
                   help="print the jobs, their env steps and CPU-hours, and which of them --out already holds "
                   "finished (and what the rest costs); run nothing")
    e.add_argument("--pretrained", type=_csv, default=(), metavar="RUN[,RUN...]",
                   help="finished pretrainings to copy in instead of training them, comma-separated run "
                   "directories (e.g. the committed pretrained/ant/hat,pretrained/ant/mcp,pretrained/ant/flat): "
                   "each stands for the pretraining of its own task, method and seed, whose settings it must have")
    e.add_argument("--pack-pretrainings", default=None, metavar="TEMPLATE",
                   help="pack every pretraining the sweep trains (`hatrl pack`) the moment it finishes, and those "
                   "already finished at the start, into TEMPLATE with {task} (the source task, e.g. "
                   "AntContinuousGoal), {method} (hat, mcp, gaussian, ...), {tag} (the run's settings: what tells "
                   "the ablation's variants apart) and {seed}, e.g. "
                   "'pretrained/{task}/{method}/seed{seed}': keep that directory (commit it) and a lost machine "
                   "costs no finished pretraining; an existing destination is never overwritten")
    e.add_argument("--export-to", default=None, metavar="DEST",
                   help="`hatrl export` the results directory into DEST each time a job finishes (the jobs "
                   "still running left out; at the start for those finished before) and after the report, e.g. "
                   "--out runs/standard-v2 --export-to results/standard-v2: keep DEST (commit it) and a lost machine "
                   "costs no finished job")
    e.add_argument("--no-report", action="store_true", help="do not write DIR/report.md at the end")
    e.add_argument("--quiet", action="store_true", help="no live view")
    e.set_defaults(func=_cmd_experiment)

    r = sub.add_parser("report", help="write DIR/report.md from an experiment's results",
                       description="Figures (PNG, PDF), tables and the paper's claims from the results in DIR "
                       "(reads result files only; never trains; --clips also renders the runs' saved policies).")
    r.add_argument("dir", metavar="DIR", help="a results directory written by `hatrl experiment`")
    c = r.add_argument_group("clips (rendered headless: MUJOCO_GL=egl if unset)")
    c.add_argument("--clips", action="store_true",
                   help="also show a GIF of each arm's best and median seed on its target task, in DIR/clips/ "
                   "(a few seconds per clip on a CPU; kept until its run's checkpoint changes)")
    c.add_argument("--clip-steps", type=int, default=None,
                   help=f"steps per clip (default: {CLIP_STEPS}: 10 s of the ant, 1.6 s of the walker)")
    c.add_argument("--clip-size", default=None,
                   help=f"WIDTHxHEIGHT of the clips in pixels (default: {CLIP_SIZE[0]}x{CLIP_SIZE[1]})")
    c.add_argument("--quiet", action="store_true", help="no line per clip rendered")
    r.set_defaults(func=_cmd_report)

    x = sub.add_parser("export", help="copy a results directory without its checkpoints (what to commit)",
                       description="Copy DIR to DEST without checkpoints, the sweep's locks, logs and outcome "
                       "records: manifests, configs, progress CSVs, rollouts, figures and the report. The jobs a sweep "
                       "started and has not finished (running now, interrupted, failed) are left out and named, so a "
                       "running sweep's finished jobs export as they finish. Files only in DEST are kept; `hatrl "
                       "report DEST` rebuilds the report from the copy.")
    x.add_argument("dir", metavar="DIR", help="a results directory written by `hatrl experiment`")
    x.add_argument("dest", metavar="DEST", help="where to copy it (e.g. results/quick in the repository)")
    x.set_defaults(func=_cmd_export)
