"""``hatrl experiment``: plan the experiments, write their manifests, run the sweep, write the report."""

from __future__ import annotations

import contextlib
import json
import signal
import string
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path

from hatrl.errors import ConfigError
from hatrl.experiments.backends import make_backend
from hatrl.experiments.jobs import PHASES, Job, JobGraph, est_seconds, fingerprint_of, plan, seed_items, short_task
from hatrl.experiments.runner import LiveView, Sweep, SweepResult
from hatrl.experiments.scales import Scale, get_scale
from hatrl.experiments.specs import Experiment, get_experiments
from hatrl.experiments.work import (
    RESULTS_ID,
    check_import,
    holds_config,
    imported_from,
    is_export_of,
    is_finished,
    safe_name,
)
from hatrl.runs import CONFIG, atomic_write_text, read_config


def manifest_dir(out: Path) -> Path:
    return out / "experiments"


SCALE_IDENTITY = ("name", "seeds", "pretrain_steps", "transfer_steps", "n_steps", "n_envs", "ppo", "family_ppo",
                  "policy_kwargs", "method_kwargs", "task_ppo", "task_env_kwargs", "task_policy_kwargs",
                  "transfer_kwargs", "transfer_ppo")
"""The Scale fields that made two manifests the same scale, for manifests written before each arm recorded its
``fingerprint`` (:func:`~hatrl.experiments.jobs.series_fingerprint`); a field a manifest lacks was empty, or
:data:`_LATER_DEFAULTS`'s value."""

_LATER_DEFAULTS = {"n_envs": 1}
"""Scale fields added after manifests began to record the scale, with the value every scale had before."""
_EMPTY_BY_DEFAULT = ("family_ppo", "policy_kwargs", "method_kwargs", "task_ppo", "task_env_kwargs",
                     "task_policy_kwargs", "transfer_kwargs", "transfer_ppo")


def _series_key(s: dict) -> tuple:
    return s["panel"], s["label"], s["x"]


def merge_manifest(old: dict, new: dict, current: dict[tuple, dict[str, list]] | None = None) -> dict:
    """``new`` with the arms of ``old`` that it does not plan again: running an experiment in parts into one
    results directory (``--tasks``/``--methods`` one after another) accumulates its arms, and the report reads
    them all. An arm planned again replaces its old entry (same panel, label and x). An old arm is kept only if
    the scale run now would plan exactly its runs: ``current`` maps each arm the whole experiment has at that scale
    (every method and task) to its seeds' :func:`~hatrl.experiments.jobs.seed_items`, and an old arm's
    fingerprint must equal theirs over the old arm's seeds; so a change of settings drops the arms it changes
    (their runs are other runs now) and keeps the others, and so does a change of the number of seeds (an arm
    run with one seed stays while the next run plans five). An old arm without a fingerprint (a
    manifest written before arms had one) is kept if the scale is the same (:data:`SCALE_IDENTITY`). The arms
come in the order of ``current`` (the whole experiment's plan), so the report lists them the same way whatever
part ran last."""
    def ident(m: dict) -> dict:
        sc = json.loads(json.dumps(m.get("scale") or {}))  # as read back: tuples are lists
        return {k: sc.get(k, {} if k in _EMPTY_BY_DEFAULT else _LATER_DEFAULTS.get(k)) for k in SCALE_IDENTITY}

    same_scale = ident(old) == ident(new)
    current = current or {}
    planned = {_series_key(s) for s in new["series"]}

    def keep(s: dict) -> bool:
        key = _series_key(s)
        if key in planned:
            return False
        fp = s.get("fingerprint")
        if fp is None:
            return same_scale
        cur, seeds = current.get(key), list(s.get("seeds") or {})
        return cur is not None and all(x in cur for x in seeds) and fingerprint_of(cur, seeds) == fp

    kept = [s for s in old.get("series", []) if keep(s)]
    # in the experiment's own order (its methods, then tasks, as a whole plan lists them), whichever part ran last
    order = {key: i for i, key in enumerate(current)}
    series = sorted(kept + list(new["series"]), key=lambda s: order.get(_series_key(s), len(order)))
    return {**new, "series": series}


def write_manifests(out: Path, manifests: list[dict],
                    current: dict[str, dict[tuple, dict[str, list]]] | None = None) -> None:
    """``<out>/experiments/<name>.json``: what the report reads to group runs into figures; merged with the
    manifest already there (:func:`merge_manifest`, ``current[experiment]`` its arms' seed items at this
    scale, :func:`fingerprints`)."""
    d = manifest_dir(out)
    d.mkdir(parents=True, exist_ok=True)
    for m in manifests:
        path = d / f"{m['experiment']}.json"
        if path.exists():
            try:
                m = merge_manifest(json.loads(path.read_text()), m, (current or {}).get(m["experiment"]))
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise ConfigError(f"{path} is not a readable experiment manifest ({e}); move it away and rerun "
                                  f"(the runs themselves are kept and skipped when done)") from e
        atomic_write_text(d / f"{m['experiment']}.json", json.dumps(m, indent=1))


def fingerprints(exps: Sequence[Experiment], scale: Scale, out: Path | None = None
                 ) -> dict[str, dict[tuple, dict[str, list]]]:
    """Every arm's seeds' :func:`~hatrl.experiments.jobs.seed_items` by experiment, for all the experiments'
    methods and variants and every task, at ``scale``: what :func:`merge_manifest` compares the arms of a manifest
    already there with. ``out``: a results directory whose manifests may hold arms of more seeds than
    ``scale`` has; the plan then covers those seeds too."""
    recorded = [_recorded_seeds(out, e.name) for e in exps] if out is not None else []
    seeds = max([scale.seeds, *recorded])
    every = tuple(dict.fromkeys(m for e in exps for m in (*e.methods, *e.variants)))
    graph, manifests = plan(list(exps), replace(scale, seeds=seeds), methods=every)
    return {m["experiment"]: {_series_key(s): {x: seed_items(graph, ids) for x, ids in s["seeds"].items()}
                              for s in m["series"]} for m in manifests}


def _recorded_seeds(out: Path, experiment: str) -> int:
    """The most seeds an arm of ``experiment``'s manifest in ``out`` has (0 if none or unreadable: writing it
    then says what is wrong)."""
    try:
        m = json.loads((manifest_dir(out) / f"{experiment}.json").read_text())
        return max((len(s.get("seeds") or {}) for s in m.get("series", [])), default=0)
    except (OSError, ValueError, AttributeError, TypeError):
        return 0


def cost_summary(graph: JobGraph, finished: frozenset[str] = frozenset()) -> str:
    """Jobs and env steps by kind (``--dry-run``); with ``finished`` job ids, the cost of what is left."""
    left = [j for jid, j in graph.jobs.items() if jid not in finished]
    by: dict[str, list[int]] = {}
    for job in left:
        phase = job.id.split("/")[1] if job.id.startswith("runs/") and job.kind != "import" else job.kind
        by.setdefault(phase, []).append(job.steps)
    rows = [f"  {k:10s} {len(v):5d} jobs {sum(v) / 1e6:9.2f}M env steps" for k, v in sorted(by.items())]
    total = sum(j.steps for j in left)
    cpu_s = sum(est_seconds(j) for j in left)
    longest = max(graph.critical_path(finished).values(), default=0.0)
    walls = ", ".join(f"{k} workers ~{max(cpu_s / k, longest) / 3600:.1f} h" for k in (2, 16, 64))
    return "\n".join(rows + [f"  {'total':10s} {len(left):5d} jobs {total / 1e6:9.2f}M env steps",
                              f"  estimated {cpu_s / 3600:.1f} CPU-hours at the measured throughput of each job's path "
                              f"and settings (hatrl.experiments.costs.config_throughput); wall: {walls} "
                              f"(longest chain {longest / 3600:.1f} h)"])


def with_pretrained(scale: Scale, runs: Sequence[str | Path]) -> tuple[Scale, dict[str, str]]:
    """``scale`` with each finished pretraining in ``runs`` (run directories, e.g. the committed
    ``pretrained/ant/hat``) standing for the pretraining of its own config's source task, method and seed
    (:attr:`~hatrl.experiments.scales.Scale.pretrained`'s ``"<source>/<method>/seed<N>"``: ``hatrl experiment
    --pretrained``); also returns the keys added, by run directory."""
    added: dict[str, str] = {}
    for r in runs:
        path = Path(r).resolve()
        if not (path / CONFIG).exists():
            raise ConfigError(f"--pretrained {r}: not a run directory (no {CONFIG}); give a finished pretraining's "
                              "run directory, e.g. pretrained/ant/hat")
        cfg = read_config(path)
        if cfg.init_from is not None:
            raise ConfigError(f"--pretrained {r} is a transfer (from {cfg.init_from}), not a pretraining: give the "
                              "run it was transferred from, or drop it")
        key = f"{short_task(cfg.task)}/{cfg.method}/seed{cfg.seed}"
        if key in added.values():
            other = next(k for k, v in added.items() if v == key)
            raise ConfigError(f"--pretrained {other} and {r} are both the pretraining {key}: give one of them")
        added[str(path)] = key
    return replace(scale, pretrained={**scale.pretrained, **{k: d for d, k in added.items()}}), added


def check_pretrained_runs(graph: JobGraph, out: Path, scale: Scale, added: dict[str, str]) -> None:
    """One clear error before anything runs, rather than a failed job mid-sweep or a silent no-op, when:

    - a pretrained run (``--pretrained``, ``added``: its path and key; or a :attr:`Scale.pretrained` key) stands for
      no pretraining of the plan (:attr:`JobGraph.importable`);
    - an import job's run differs from the pretraining it stands for (settings, unfinished:
      :func:`~hatrl.experiments.work.check_import`);
    - ``out`` already holds something else at an import job's place (another import, a run trained there, a
      leftover), which the sweep would keep or fail on;
    - ``out`` holds an imported run where the plan trains one (``hatrl demo --full`` into a plain demo's
      directory), which the sweep would take as trained."""
    importable = ", ".join(sorted(graph.importable)) or "none"
    why = ("a staged pretraining (primitive quality, trajectories), a variant's or an ablation's is always "
           "trained; check --scale, --seeds and --methods")
    given_as = {k: d for d, k in added.items()}
    for key in scale.pretrained:
        if key in graph.pretrained_used:
            continue
        given = given_as.get(key)
        what = f"--pretrained {given} is the pretraining {key}" if given else f"the pretrained run key {key!r}"
        raise ConfigError(f"{what}, which no pretraining of this plan can stand for (those it can: {importable}; "
                          f"{why}): drop it")
    for job in graph.jobs.values():
        run = out / job.id
        if job.kind == "import":
            assert job.source is not None
            check_import(job, out)
            if not run.exists() or not any(run.iterdir()):
                continue
            there = imported_from(run)
            if (is_finished(job, out) and there == str(Path(job.source).resolve())) or \
                    is_export_of(job, out):
                continue  # imported by an earlier run of this sweep, or exported without its checkpoint: copied again
            held = (f"an import of {there}" if there else
                    "a run trained there" if is_finished(job, out) else "an unfinished or other run")
            raise ConfigError(f"{run} holds {held}, not the pretrained run {job.source}, and the sweep would "
                              "keep it: use a new --out, or move that run away to import this one")
        elif job.kind == "train" and job.id.startswith("runs/pretrain/") and imported_from(run) is not None:
            raise ConfigError(f"{run} holds a run imported from {imported_from(run)}, where this plan trains one "
                              "(e.g. `hatrl demo --full` into a plain demo's directory): use a new --out, or give "
                              "that run with --pretrained")


PACK_FIELDS = ("task", "method", "tag", "seed")
"""The fields of ``--pack-pretrainings``'s destination template: the source task's short name, the hatrl method,
the run's settings tag (the job id's directory after the task, e.g. ``hat-alpha0-...``: what tells the ablation's
variants of one method apart) and the seed."""


def check_pack_template(template: str) -> None:
    """A ConfigError unless ``template`` formats with :data:`PACK_FIELDS` alone and names the seed and the method or
    the tag (a sweep's pretrainings need destinations of their own; :func:`pack_destinations` checks the plan)."""
    fields = ", ".join("{" + f + "}" for f in PACK_FIELDS)
    try:
        used = {f.split(".")[0].split("[")[0] for _, f, _, _ in string.Formatter().parse(template) if f}
        template.format(task="T", method="M", tag="G", seed=0)
    except (KeyError, IndexError, ValueError, AttributeError) as e:
        raise ConfigError(f"--pack-pretrainings {template!r}: {type(e).__name__} {e}; the template takes {fields}, "
                          "e.g. 'pretrained/{task}/{method}/seed{seed}'") from None
    if "seed" not in used or not used & {"method", "tag"}:
        raise ConfigError(f"--pack-pretrainings {template!r} must contain {{seed}} and {{method}} or {{tag}} (each "
                          "pretraining its own destination), e.g. 'pretrained/{task}/{method}/seed{seed}'")


def _packable(job: Job) -> bool:
    return job.kind == "train" and job.id.startswith("runs/pretrain/") and "/staged/" not in job.id


def pack_destination(template: str, job: Job) -> Path:
    """Where :func:`pretraining_packer` packs pretraining ``job``."""
    cfg = job.config or {}
    tag = job.id.split("/")[3]  # runs/pretrain/<task>/<tag>/<budget>/seed<N>
    return Path(template.format(task=short_task(cfg.get("task", "")), method=cfg.get("method", ""), tag=tag,
                                seed=job.seed))


def check_pack_destinations(template: str, graph: JobGraph) -> None:
    """A ConfigError naming them when two pretrainings of the plan would be packed to one destination (e.g. the
    ablation's variants, all of method ``hat``, under a template without ``{tag}``)."""
    seen: dict[Path, str] = {}
    for job in graph.jobs.values():
        if _packable(job):
            dest = pack_destination(template, job)
            if dest in seen:
                raise ConfigError(f"--pack-pretrainings {template!r} packs two pretrainings into {dest}: "
                                  f"{seen[dest]} and {job.id}; add {{tag}} (their settings) or {{task}} to it, e.g. "
                                  "'pretrained/{task}/{tag}/seed{seed}'")
            seen[dest] = job.id


def pretraining_packer(template: str, out: Path) -> Callable[[Job], str | None]:
    """The sweep's ``on_done`` for ``--pack-pretrainings``: each finished pretraining trained by the plan (not
    an import, not a staged one, not an exported copy) packed by ``hatrl pack`` into ``template`` formatted with
    its source task's short name, hatrl method, settings tag and seed, so that a lost machine costs no finished
    pretraining once that directory is kept (committed, copied off). A destination that exists is never
    overwritten: one holding a pack of this job (its recorded source ends in the job's id: the same job of any
    results directory, wherever it lies) with its config is taken as done, anything else (another version's pack of
    the same job id included) is left as it is and said."""
    from hatrl.pack import PACKED, pack_run
    from hatrl.runs import results_only

    def pack(job: Job) -> str | None:
        if not _packable(job):
            return None
        dest, run = pack_destination(template, job), out / job.id
        if results_only(run):  # an exported run (no checkpoint): nothing to pack, and already kept where it was
            return None
        if dest.exists():
            try:
                source = str(json.loads((dest / PACKED).read_text())["source"])
            except (OSError, ValueError, KeyError, TypeError):
                source = None
            if source is not None and source.rstrip("/").endswith("/" + job.id):
                if holds_config(dest, job, out):
                    return None  # packed by an earlier sweep
                return (f"not packed: {dest} holds a pack of {job.id} made with other settings (another version "
                        "of the scale: their job ids are the same); left as it is (give another template)")
            return f"not packed: {dest} exists and is no pack of {job.id}; left as it is (give another template)"
        try:  # the source as the user would name it (PACKED.json records it): relative where it can be
            src = run.relative_to(Path.cwd())
        except ValueError:
            src = run
        info = pack_run(src, dest)
        return f"packed  {job.id} -> {dest}" + ("" if info.get("finished") else " (unfinished)")

    return pack


def check_no_results_only(graph: JobGraph, out: Path) -> None:
    """Refuse, before anything runs, a sweep with a job that needs the checkpoint of a run ``out`` holds as finished
    results without one (:func:`hatrl.runs.results_only`: e.g. ``hatrl export``'s copy used as ``--out``): a
    transfer or rollout not yet done on a pretraining exported there could neither start from it nor train it
    again without losing those results. Exported runs whose dependants are all finished are simply done (a sweep
    over more seeds or arms into an export runs only what is missing). Imports are copied in again from their
    source."""
    from hatrl.runs import results_only

    exported = {jid for jid, j in graph.jobs.items() if j.kind in ("train", "extend") and results_only(out / jid)}
    needed = [(dep, jid) for jid, j in graph.jobs.items() for dep in j.deps
              if dep in exported and not is_finished(j, out)]
    if needed:
        runs = sorted({dep for dep, _ in needed})
        seeds = sorted({graph.jobs[d].seed for d in runs})
        raise ConfigError(
            f"{len(runs)} runs in {out} that this sweep needs the checkpoints of are there as finished results "
            f"without their checkpoints (as `hatrl export` copies them), e.g. {needed[0][0]}, which "
            f"{needed[0][1]} starts from: they are kept, not trained again. Run only the other seeds "
            f"(--only-seeds; these are of seeds {','.join(map(str, seeds))}), give the checkpoints with "
            f"--pretrained, or use a new --out")


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM (``kill``, ``pkill``, a scheduler preempting the job) stops the sweep as Ctrl-C does: its running
    jobs are stopped and recorded ``interrupted``, the status says so, and a rerun resumes them. Without it the
    process died at once and left its jobs recorded ``running`` until a later sweep repaired the status. Only in
    the main thread (Python delivers signals there alone)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run_experiments(name: str | Sequence[Experiment], scale: str | Scale, out: str | Path | None,
                    seeds: int | None = None,
                    workers: int | None = None, backend: str = "local", address: str | None = None,
                    retries: int = 1, methods: tuple[str, ...] | None = None, tasks: tuple[str, ...] | None = None,
                    dry_run: bool = False, quiet: bool = False, report: bool = True,
                    pretrained: Sequence[str | Path] = (),
                    only_seeds: Sequence[int] | None = None,
                    only_phases: Sequence[str] | None = None,
                    pack_pretrainings: str | None = None,
                    export_to: str | Path | None = None) -> SweepResult | None:
    """Plan experiment ``name`` (or ``all``, or a list of :class:`Experiment`) at ``scale`` into ``out`` and run it;
    returns ``None`` for a dry run. ``pretrained``: finished pretrainings to copy in instead of training them
    (:func:`with_pretrained`). ``only_seeds``: run only these seeds' jobs and the jobs they need
    (:meth:`JobGraph.restricted`); the manifests still hold every seed, so the report covers whatever of them is
    finished in ``out``: one sweep's seeds split across machines or sessions, merged with ``hatrl export``.
    ``only_phases`` (of :data:`~hatrl.experiments.jobs.PHASES`): likewise only these phases' jobs, e.g. the
    pretrainings (and their source evaluations) alone, to pack them before any transfer starts.
    ``pack_pretrainings``: a destination template (:func:`pretraining_packer`): every pretraining the sweep trains
    is packed there the moment it finishes (and those already finished, at the start). ``export_to``: a directory
    that :func:`export_results` copies ``out`` into each time a job finishes (at the start for those finished
    before) and after the report
    (:func:`results_exporter`), so that a lost machine costs no finished job once that directory is kept."""
    if out is None:
        if not dry_run:
            raise ConfigError("give the results directory (--out) of the sweep; only a dry run goes without one")
        with tempfile.TemporaryDirectory() as tmp:  # a directory that holds nothing: every job is left to run
            return run_experiments(name, scale, Path(tmp) / "none", seeds=seeds, methods=methods, tasks=tasks,
                                   dry_run=True, pretrained=pretrained, only_seeds=only_seeds,
                                   only_phases=only_phases, pack_pretrainings=pack_pretrainings,
                                   export_to=export_to)
    exps = get_experiments(name) if isinstance(name, str) else list(name)
    if not isinstance(name, str):
        name = "+".join(e.name for e in exps)
    sc = scale if isinstance(scale, Scale) else get_scale(scale, seeds)
    if isinstance(scale, Scale) and seeds is not None:
        raise ConfigError("give the seeds in the Scale")
    if pack_pretrainings is not None:
        check_pack_template(pack_pretrainings)
    sc, added = with_pretrained(sc, pretrained)
    out = Path(out).resolve()
    if export_to is not None:
        check_export_destination(out, export_to, "--export-to", scale=sc.name)
    graph, manifests = plan(exps, sc, methods=methods, tasks=tasks)
    check_pretrained_runs(graph, out, sc, added)
    if pack_pretrainings is not None:
        check_pack_destinations(pack_pretrainings, graph)
    if only_seeds is not None:
        bad = sorted({s for s in only_seeds if not 0 <= s < sc.seeds})
        if bad or not only_seeds:  # (the CLI refuses an empty list itself)
            raise ConfigError(f"--only-seeds {','.join(map(str, only_seeds))}: give seeds from 0 to {sc.seeds - 1} "
                              f"(the scale's {sc.seeds} seeds; --seeds changes how many)")
    if only_phases is not None:
        bad_phases = sorted(set(only_phases) - set(PHASES))
        if bad_phases or not only_phases:
            raise ConfigError(f"--only-phases {','.join(only_phases)}: give phases of {', '.join(PHASES)}, "
                              "comma-separated, e.g. pretrain")
    if only_seeds is not None or only_phases is not None:
        graph = graph.restricted(only_seeds, only_phases)
    label = f"{name}/{sc.name}"
    if only_seeds is not None:
        label += f" (seeds {','.join(map(str, sorted(set(only_seeds))))})"
    if only_phases is not None:
        label += f" ({'+'.join(p for p in PHASES if p in set(only_phases))} only)"
    check_no_results_only(graph, out)
    if dry_run:
        print(f"{label}: {sc.seeds} seeds, pretraining {sc.pretrain_steps:,} and transfer {sc.transfer_steps:,} "
              f"env steps\n{cost_summary(graph)}")
        # What a rerun into an existing --out would skip (the sweep's own test: complete runs of the same config).
        done = frozenset(jid for jid, j in graph.jobs.items() if is_finished(j, out)) if out.is_dir() else frozenset()
        if done:
            print(f"{len(done)} of {len(graph)} jobs already finished in {out}; left to run:\n"
                  f"{cost_summary(graph, done)}")
        for jid in graph.jobs:
            print(f"  {jid}" + ("  (finished)" if jid in done else ""))
        return None
    out.mkdir(parents=True, exist_ok=True)
    write_manifests(out, manifests, fingerprints(exps, sc, out))
    be = make_backend(backend, out, workers, address)
    view = LiveView(quiet=quiet)
    view.event(f"{label}: {len(graph)} jobs on {backend} ({be.slots} at once) -> {out}")
    try:
        with _sigterm_interrupts():
            on_done = _chained(pretraining_packer(pack_pretrainings, out) if pack_pretrainings is not None else None,
                               results_exporter(out, export_to) if export_to is not None else None)
            res = Sweep(graph, out, be, retries=retries, view=view, name=label, on_done=on_done).run()
    finally:
        be.shutdown()
    if res.failed:
        print(f"{label}: {len(res.failed)} jobs failed ({len(res.blocked)} blocked); errors and logs in "
              f"{out / 'sweep' / 'jobs'}:", file=sys.stderr)
        for jid, err in res.failed.items():
            print(f"  {jid}: {err}", file=sys.stderr)
    print(f"{label}: {len(res.done)}/{len(graph)} jobs finished ({len(res.skipped)} already were)"
          + ("" if res.ok else "; rerun the same command to retry and resume"), file=sys.stderr)
    if report and not res.interrupted:
        from hatrl.analysis.report import write_report

        path = write_report(out)
        print(f"report: {path}", file=sys.stderr)
    if export_to is not None:
        n, size, left = export_results(out, export_to)
        print(f"exported {n} files ({size / 1e6:.1f} MB) to {export_to}"
              + (f", leaving out {len(left)} unfinished jobs" if left else ""), file=sys.stderr)
    return res


def _chained(*hooks: Callable[[Job], str | None] | None) -> Callable[[Job], str | None] | None:
    """One ``on_done`` calling each of ``hooks`` (None: none) in turn; their messages joined by newlines."""
    live = [h for h in hooks if h is not None]
    if not live:
        return None

    def run(job: Job) -> str | None:
        msgs = [m for m in (h(job) for h in live) if m]
        return "\n".join(msgs) or None

    return run


def check_export_destination(out: Path, dest: str | Path, flag: str = "export destination",
                             scale: str | None = None) -> None:
    """Refuse an export destination that is ``out`` or lies inside it (the copy would copy itself), and one whose
    experiments were run at another scale than ``out``'s (or ``scale``, the sweep's about to run): two versions of
    the standard scale have the same job ids, so one's export would overwrite the other's runs."""
    d = Path(dest).resolve()
    if d == out.resolve() or out.resolve() in d.parents:
        raise ConfigError(f"{flag} {dest} must lie outside the results directory {out} (e.g. results/standard "
                          f"for --out runs/standard)")
    if d.exists() and not d.is_dir():
        raise ConfigError(f"{flag} {dest} is a file; give a directory (a results directory's copy)")
    ours = ({scale} if scale is not None else set()) | _manifest_scales(out)
    theirs = _manifest_scales(d)
    if ours and theirs and ours != theirs:
        raise ConfigError(f"{flag} {dest} holds results of scale {', '.join(sorted(theirs))} and {out} of "
                          f"{', '.join(sorted(ours))}: give each scale (version) a directory of its own (e.g. "
                          "results/standard-v2)")


def _manifest_scales(out: Path) -> set[str]:
    """The scale names the experiment manifests of results directory ``out`` record (unreadable ones left out)."""
    names = set()
    for f in sorted(manifest_dir(out).glob("*.json")) if manifest_dir(out).is_dir() else []:
        try:
            names.add(str(json.loads(f.read_text())["scale"]["name"]))
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return names


def results_exporter(out: Path, dest: str | Path) -> Callable[[Job], str | None]:
    """The sweep's ``on_done`` for ``--export-to``: :func:`export_results` of ``out`` into ``dest`` whenever a job
    has finished since the last export (the sweep's events file changed: the jobs already finished at the start
    make one export, not one each). The jobs still running are left out, as ``hatrl export`` leaves them."""
    seen: list[tuple[int, int] | None] = [None]

    def export(job: Job) -> str | None:
        ev = out / "sweep" / "events.jsonl"
        try:
            st = ev.stat()
            key: tuple[int, int] | None = (st.st_mtime_ns, st.st_size)
        except OSError:
            key = None
        if key is not None and key == seen[0]:
            return None
        n, size, left = export_results(out, dest)
        seen[0] = key
        return f"exported {n} files ({size / 1e6:.1f} MB) to {dest} after {job.id}" + (
            f" ({len(left)} unfinished jobs left out)" if left else "")

    return export


EXPORT_SKIP_NAMES = ("checkpoint.pt", RESULTS_ID)
EXPORT_SKIP_DIRS = ("sweep/locks", "sweep/logs", "sweep/outcomes")
"""What :func:`export_results` leaves out: checkpoints (tens of MB per sweep), the sweep's locks, per-job logs and
outcome records (machine-specific, regenerated by any rerun), the results directory's id (a copy is another
directory). Temporary files (``*.tmp``, and ``.tmp-*``: a clip whose rendering was killed) and ``*.log`` too."""


def unfinished_jobs(out: Path) -> list[str]:
    """The jobs of results directory ``out`` that a sweep started and did not finish: their last event in
    ``sweep/events.jsonl`` (every sweep into ``out`` appends there) is ``running`` (a sweep runs them now, or died
    while it did), ``interrupted`` or ``failed``. A job without events (imported, or finished before this file
    existed) is not one of them."""
    last: dict[str, str] = {}
    try:
        lines = (out / "sweep" / "events.jsonl").read_text().splitlines()
    except OSError:
        return []
    for line in lines:
        try:
            ev = json.loads(line)
            last[ev["job"]] = ev["event"]
        except (json.JSONDecodeError, KeyError, TypeError):
            continue  # a line still being written by a running sweep
    return sorted(j for j, e in last.items() if e != "done")


def export_results(out: str | Path, dest: str | Path) -> tuple[int, int, list[str]]:
    """Copy results directory ``out`` to ``dest`` without checkpoints and sweep internals: what to commit
    (manifests, configs, progress CSVs, rollouts, figures, report, sweep status and events). The directories of
    the jobs a sweep started and has not finished (:func:`unfinished_jobs`: running now, interrupted, failed) and
    their job records are left out, so that a running sweep's finished jobs can be exported as they finish: a
    later export adds the others once they are done, and what ``dest`` holds of them already stays. Files already in
    ``dest`` are overwritten by their new versions; files only in ``dest`` (e.g. notes) are kept, but for the
    clips of earlier picks (a GIF under ``dest/clips/`` that ``out/clips/`` no longer has: the report renders
    each arm's best and median seed, and a new seed moves them), which the report links nowhere. Progress CSVs
    are written as ``hatrl pack`` writes them, floats at :data:`hatrl.pack.PROGRESS_DIGITS` significant digits
    (half the size; the figures are the same to the pixel, a report written from the copy may differ in a last
    printed digit). Returns ``(files copied, bytes written, the unfinished jobs left out)``."""
    import shutil

    from hatrl.pack import round_progress

    out, dest = Path(out).resolve(), Path(dest).resolve()
    if not (out / "experiments").is_dir():
        raise ConfigError(f"{out} is not a results directory of `hatrl experiment` (no experiments/ in it)")
    check_export_destination(out, dest)
    unfinished = unfinished_jobs(out)
    skip_dirs = (*EXPORT_SKIP_DIRS, *unfinished)
    skip_records = {f"sweep/jobs/{safe_name(j)}.json" for j in unfinished}
    n = size = 0
    for f in sorted(out.rglob("*")):
        rel = f.relative_to(out)
        if not f.is_file() or f.name in EXPORT_SKIP_NAMES or f.suffix in (".tmp", ".log") \
                or f.name.startswith(".tmp-") or rel.as_posix() in skip_records \
                or any(rel.as_posix().startswith(d + "/") for d in skip_dirs):
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if f.name == "progress.csv":
            round_progress(f, target)
        else:
            shutil.copy2(f, target)
        n, size = n + 1, size + target.stat().st_size
    from hatrl.analysis.clips import CLIPS_DIR

    if (out / CLIPS_DIR).is_dir():
        for gif in (dest / CLIPS_DIR).rglob("*.gif"):
            if not (out / gif.relative_to(dest)).exists():
                gif.unlink()
    return n, size, unfinished
