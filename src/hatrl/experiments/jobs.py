"""The job graph: every (task, method, seed, phase) of an experiment is one :class:`Job`, and a pretraining is one
job however many transfers need it.

Jobs are named by what they compute, so equal work gets equal ids and is shared: within one experiment (the
HAT pretraining of seed 0 feeds the HAT transfer, the period sweep and the ablation's full variant) and across
experiments run into the same results directory. A job id is also its path under the results directory::

    runs/pretrain/<source>/<method><kwargs>/<steps>/seed<s>
    runs/pretrain/<source>/<method><kwargs>/staged/<b1>-<b2>-...-<bk>/seed<s>     (stage k of a staged run)
    runs/scratch/<target>/gaussian/<steps>/seed<s>
    runs/transfer/<target>/<method><kwargs>/<steps>/from-<pretraining>[.seed<p>]/seed<s>
    runs/transfer/<target>/<method><kwargs>/staged/<b1>-...-<bk>/from-<pretraining>[.seed<p>]/seed<s>
    rollouts/<kind>/<params>/<run id without runs/>

``.seed<p>``: the transfer of seed s starts from the pretraining of seed p, not its own
(:attr:`~hatrl.experiments.scales.Scale.pretrain_seed`), so it is another run than one from seed s's.

``<kwargs>`` lists only the method kwargs that differ from the method's defaults (``hat-alpha0``); the saved
config holds them all, resolved, so a run is self-describing.

**Staged runs** (several checkpoints along one run, for primitive quality and trajectories). ``hatrl train
--resume`` refuses a changed config, and rightly: a run directory is one config. So stage k is its own run
directory: an ``extend`` job copies stage k-1's finished checkpoint and progress.csv into a new run directory
whose config differs only in ``total_steps``, then resumes it. Since resume is exact and nothing in training
depends on ``total_steps`` (no annealing at these settings), stage k is the same run as one trained straight to
b_k, and the chain costs b_K env steps, not the sum of the stages.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hatrl.config import PPOConfig, TrainConfig
from hatrl.errors import ConfigError
from hatrl.experiments.scales import Scale
from hatrl.experiments.specs import EXPERIMENTS, Arm, Experiment, Rollout, fmt_steps, select_methods
from hatrl.paper import VARIANT_METHODS, MethodSpec
from hatrl.policies.composite_config import REMOVED_OPTIONS
from hatrl.presets import policy_family


def task_id(name: str) -> str:
    """``AntArc3 -> hatrl/AntArc3-v0``; an id with a ``/`` or ``-v`` (any Gymnasium id) is kept."""
    return name if ("/" in name or "-v" in name) else f"hatrl/{name}-v0"


def short_task(task: str) -> str:
    """``hatrl/AntArc3-v0 -> AntArc3`` (path components and labels)."""
    name = task.split("/")[-1]
    return name[:-3] if name.endswith("-v0") else name


@dataclass(frozen=True)
class Job:
    """One unit of work of a sweep. Plain data (JSON round trip), so it travels to a Ray worker unchanged."""

    id: str
    """Unique name and path of its output under the results directory."""
    kind: str
    """``train`` (a run from scratch or a transfer), ``extend`` (the next stage of a staged run), ``import`` (a
    finished run copied in from :attr:`source`) or ``rollout``."""
    seed: int
    config: dict[str, Any] | None = None
    """``TrainConfig.to_dict()`` with ``init_from`` None: the source is :attr:`init_from`, resolved at run time."""
    init_from: str | None = None
    """Job id of the run a transfer starts from."""
    extends: str | None = None
    """Job id of the finished stage an ``extend`` job continues."""
    rollout: dict[str, Any] | None = None
    """``{"kind", "run" (job id), "params"}`` of a rollout job."""
    deps: tuple[str, ...] = ()
    steps: int = 0
    """Environment steps of work, for the ETA."""
    source: str | None = None
    """The run directory an ``import`` job copies in (a finished pretraining trained elsewhere, with this job's
    config: :attr:`~hatrl.experiments.scales.Scale.pretrained`)."""

    def train_config(self, out: Path) -> TrainConfig:
        """The run's TrainConfig, with ``init_from`` resolved under results directory ``out``."""
        assert self.config is not None, f"{self.id} is not a training job"
        init = str((out / self.init_from).resolve()) if self.init_from else None
        return TrainConfig.from_dict({**self.config, "init_from": init})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Job:
        return cls(**{**d, "deps": tuple(d.get("deps", ()))})


def _v(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list | tuple):
        return "x".join(_v(x) for x in v)
    return str(v)


def policy_tag(kwargs: dict[str, Any]) -> str:
    """``{"log_std_init": -0.693} -> "-log_std_init-0.693"``: kwargs as a job id suffix, sorted by key (the
    method kwargs that differ from their defaults, or an arm's policy kwargs)."""
    return "".join(f"-{k}{_v(v)}" for k, v in sorted(kwargs.items()))


def ppo_tag(ppo: dict[str, Any]) -> str:
    """``{"lr": 6e-5, "group_lr": {"gating": 2e-4}} -> "-group_lr.gating0.0002-lr6e-05"``: PPO fields as a job id
    suffix, sorted, nested keys joined by a dot (a transfer's own PPO, :attr:`Scale.transfer_ppo`: a run made with
    other PPO settings than the scale's is another job, so it never meets a finished run of the old ones)."""
    flat: dict[str, Any] = {}
    for k, v in ppo.items():
        if isinstance(v, dict):
            flat.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            flat[k] = v
    return policy_tag(flat)


def kwargs_tag(method: str, given: dict[str, Any], transfer: bool) -> tuple[str, dict[str, Any]]:
    """``("-alpha0", resolved kwargs)``: the non-default entries of ``given`` as a path suffix, and every kwarg
    resolved against the registered method (a ConfigError names the registered methods if it is unknown)."""
    from hatrl.methods import get_method

    m = get_method(method, transfer=transfer)
    resolved = m.resolve_kwargs(dict(given), transfer=transfer)
    defaults = m.transfer_kwargs if transfer else m.method_kwargs
    diff = {k: v for k, v in resolved.items() if k not in defaults or defaults[k] != v}
    return policy_tag(diff), resolved


PHASES = ("pretrain", "transfer", "scratch")
"""The phases of a sweep's jobs (:meth:`JobGraph.phase`): what ``hatrl experiment --only-phases`` selects."""


class JobGraph:
    """Jobs by id, in insertion order, deduplicated: adding an equal job again returns its id; adding a different
    job under a taken id is a bug in the specs and raises."""

    def __init__(self) -> None:
        self.jobs: dict[str, Job] = {}
        self.importable: set[str] = set()
        """``"<source>/<method>/seed<N>"`` of every pretraining a finished run may stand for (not a staged one, not
        a variant's or an ablation's): what ``--pretrained`` can be given."""
        self.pretrained_used: set[str] = set()
        """The :attr:`~hatrl.experiments.scales.Scale.pretrained` keys some import job of the graph came from."""

    def add(self, job: Job) -> str:
        old = self.jobs.get(job.id)
        if old is not None:
            if old != job:
                raise ValueError(f"two different jobs share the id {job.id}:\n{old}\n{job}")
            return job.id
        missing = [d for d in job.deps if d not in self.jobs]
        if missing:
            raise ValueError(f"{job.id} depends on jobs not in the graph: {missing}")
        self.jobs[job.id] = job
        return job.id

    def phase(self, job_id: str) -> str:
        """The phase a job belongs to, one of :data:`PHASES`: a run's is its kind of training (``pretrain``, also
        for an imported or staged pretraining; ``transfer``; ``scratch``), a rollout's that of the run it rolls
        out (a pretraining's source evaluation is ``pretrain``)."""
        job = self.jobs[job_id]
        if job.kind == "rollout" and job.rollout is not None:
            return self.phase(job.rollout["run"])
        return job.id.split("/")[1]

    def restricted(self, seeds: Iterable[int] | None = None, phases: Iterable[str] | None = None) -> JobGraph:
        """The jobs of ``seeds`` (None: every seed) in ``phases`` (None: every phase, :meth:`phase`) and every job
        they (transitively) need, in this graph's order: a transfer of seed 3 from seed 0's pretraining
        (:attr:`~hatrl.experiments.scales.Scale.pretrain_seed`) keeps that pretraining. ``importable`` and
        ``pretrained_used`` are the whole graph's (what the plan was made with)."""
        want = None if seeds is None else set(seeds)
        in_phases = None if phases is None else set(phases)
        keep: set[str] = set()
        stack = [jid for jid, j in self.jobs.items()
                 if (want is None or j.seed in want) and (in_phases is None or self.phase(jid) in in_phases)]
        while stack:
            jid = stack.pop()
            if jid not in keep:
                keep.add(jid)
                stack.extend(self.jobs[jid].deps)
        g = JobGraph()
        g.jobs = {jid: j for jid, j in self.jobs.items() if jid in keep}
        g.importable, g.pretrained_used = set(self.importable), set(self.pretrained_used)
        return g

    def dependents(self) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {j: [] for j in self.jobs}
        for job in self.jobs.values():
            for d in job.deps:
                out[d].append(job.id)
        return out

    def downstream(self, job_id: str) -> set[str]:
        """Every job that (transitively) needs ``job_id``."""
        dep = self.dependents()
        seen: set[str] = set()
        stack = list(dep[job_id])
        while stack:
            j = stack.pop()
            if j not in seen:
                seen.add(j)
                stack.extend(dep[j])
        return seen

    def critical_path(self, finished: frozenset[str] = frozenset()) -> dict[str, float]:
        """Estimated seconds of the longest chain of jobs starting at each job (itself included); ``finished``
        jobs count 0 s."""
        dep = self.dependents()
        memo: dict[str, float] = {}
        for jid in reversed(list(self.jobs)):  # insertion order is topological: dependents come later
            own = 0.0 if jid in finished else est_seconds(self.jobs[jid])
            memo[jid] = own + max((memo[d] for d in dep[jid]), default=0.0)
        return memo

    def __len__(self) -> int:
        return len(self.jobs)


def est_seconds(job: Job) -> float:
    """A job's expected duration on one worker, from :func:`~hatrl.experiments.costs.throughput` at its path and
    settings (:func:`~hatrl.experiments.costs.config_throughput`)."""
    from hatrl.experiments.costs import config_throughput, throughput

    if not job.config:
        return job.steps / throughput("rollout")
    return job.steps / config_throughput(job.config)


# ------------------------------------------------------------------------------------------------ arms -> jobs

def _config(task: str, method: str, steps: int, seed: int, kwargs: dict[str, Any], scale: Scale,
            policy_kwargs: dict[str, Any], ppo: dict[str, Any] | None = None) -> dict[str, Any]:
    """``ppo``: PPO fields over the scale's, its policy family's and the task's (a transfer's,
    :attr:`Scale.transfer_ppo`)."""
    # tensorboard off: progress.csv holds the same numbers and the sweep writes many runs.
    cfg = TrainConfig(task=task_id(task), method=method, total_steps=steps, seed=seed, method_kwargs=kwargs,
                      n_envs=scale.n_envs,
                      env_kwargs=dict(scale.task_env_kwargs.get(short_task(task), {})),
                      policy_kwargs=dict(policy_kwargs), tensorboard=False, checkpoint_every=scale.checkpoint_every,
                      ppo=PPOConfig(**{**scale.ppo, **scale.family_ppo.get(policy_family(method), {}),
                                       **scale.task_ppo.get(short_task(task), {}), **(ppo or {}),
                                       "n_steps": scale.n_steps}))
    return cfg.to_dict()


def _chain(graph: JobGraph, base: str, tail: str, chain: tuple[int, ...], upto: int, make: Any,
           first_deps: tuple[str, ...], first_init: str | None) -> str:
    """Add stages ``chain[0] .. upto`` of a staged run; returns the id of stage ``upto``."""
    if upto not in chain or list(chain) != sorted(set(chain)):
        raise ValueError(f"stage {upto} must be one of the increasing budgets {chain}")
    prev: str | None = None
    for i, b in enumerate(chain[: chain.index(upto) + 1]):
        jid = f"{base}/staged/{'-'.join(fmt_steps(c) for c in chain[: i + 1])}{tail}"
        if prev is None:
            graph.add(Job(jid, "train", **make(b), init_from=first_init, deps=first_deps, steps=b))
        else:
            graph.add(Job(jid, "extend", **make(b), init_from=first_init, extends=prev,
                          deps=(prev, *first_deps), steps=b - chain[i - 1]))
        prev = jid
    assert prev is not None
    return prev


def spec_policy_kwargs(m: MethodSpec, scale: Scale, task: str | None) -> dict[str, Any]:
    """The policy kwargs of method spec ``m``'s first run at ``scale``, on ``task`` (the task it builds its
    networks on; required, so that no caller loses a task's calibration unawares): the spec's, with the scale's
    calibration of the policy's family (:func:`~hatrl.presets.policy_family`) on top, and the task's
    (:attr:`Scale.task_policy_kwargs`) on top of that."""
    first = m.pretrain if m.pretrain is not None else m.transfer
    assert first is not None, f"{m.key}: a method spec needs a pretraining or a transfer method"
    family = policy_family(first)
    by_task = scale.task_policy_kwargs.get(short_task(task), {}) if task is not None else {}
    return {**m.policy_kwargs, **scale.policy_kwargs.get(family, {}), **by_task.get(family, {})}


def add_arm(graph: JobGraph, arm: Arm, seed: int, scale: Scale) -> dict[str, Any]:
    """Add the jobs of one arm and seed; returns ``{"run", "pretrain", "rollouts": {kind: id}}`` (job ids)."""
    m = arm.method
    pk = spec_policy_kwargs(m, scale, arm.source if m.pretrain is not None else arm.target)
    pre_id: str | None = None
    ps = seed if scale.pretrain_seed is None else scale.pretrain_seed  # the seed of the pretraining it starts from
    if m.pretrain is not None:
        assert arm.source is not None, f"{arm.label}: pretraining needs a source task"
        given = {**scale.method_kwargs.get(m.pretrain, {}), **m.pretrain_kwargs}
        tag, kw = kwargs_tag(m.pretrain, given, transfer=False)
        base = f"runs/pretrain/{short_task(arm.source)}/{m.pretrain}{tag}{policy_tag(pk)}"

        def make_pre(b: int) -> dict[str, Any]:
            return {"seed": ps, "config": _config(arm.source, m.pretrain, b, ps, kw, scale, pk)}

        # a pretrained run stands for the method's own pretraining: a staged one or a variant's is trained
        key = f"{short_task(arm.source)}/{m.pretrain}"
        imported = None
        if not arm.pretrain_chain and not m.pretrain_kwargs:
            graph.importable.add(f"{key}/seed{ps}")
            used = f"{key}/seed{ps}" if f"{key}/seed{ps}" in scale.pretrained else key
            imported = scale.pretrained.get(used)
            if imported is not None:
                graph.pretrained_used.add(used)
        if arm.pretrain_chain:
            pre_id = _chain(graph, base, f"/seed{ps}", arm.pretrain_chain, arm.pretrain_steps, make_pre, (), None)
        elif imported is not None:
            pre_id = graph.add(Job(f"{base}/{fmt_steps(arm.pretrain_steps)}/seed{ps}", "import",
                                   **make_pre(arm.pretrain_steps), source=str(imported)))
        else:
            pre_id = graph.add(Job(f"{base}/{fmt_steps(arm.pretrain_steps)}/seed{ps}", "train",
                                   **make_pre(arm.pretrain_steps), steps=arm.pretrain_steps))
    run_id = pre_id
    if arm.target is not None:
        assert m.transfer is not None, f"{arm.label}: a target task needs a transfer method"
        transfer = pre_id is not None
        # a transfer's own settings at this scale (Scale.transfer_kwargs/transfer_ppo, by hatrl method) under the
        # method spec's kwargs (a period arm's P, hat-keep's kept gating)
        given = {**scale.transfer_kwargs.get(m.transfer, {}), **m.transfer_kwargs} if transfer else m.transfer_kwargs
        run_ppo = (scale.transfer_ppo.get(m.transfer, {}) if m.transfer_ppo is None else m.transfer_ppo) \
            if transfer else {}
        tag, kw = kwargs_tag(m.transfer, given, transfer=transfer)
        tag += ppo_tag(run_ppo)
        if not transfer:  # Scratch: the policy kwargs are its own; a transfer's are its source's (in from-...)
            tag += policy_tag(pk)

        def make_run(b: int) -> dict[str, Any]:
            return {"seed": seed, "config": _config(arm.target, m.transfer, b, seed, kw, scale, pk, run_ppo)}

        if transfer:
            assert pre_id is not None
            src = "from-" + pre_id.removeprefix("runs/pretrain/").rsplit("/seed", 1)[0].replace("/", ".")
            if ps != seed:  # from another seed's pretraining (Scale.pretrain_seed): another run than from its own
                src += f".seed{ps}"
            base, tail, deps = (f"runs/transfer/{short_task(arm.target)}/{m.transfer}{tag}", f"/{src}/seed{seed}",
                                (pre_id,))
        else:
            base, tail, deps = f"runs/scratch/{short_task(arm.target)}/{m.transfer}{tag}", f"/seed{seed}", ()
        if arm.transfer_chain:
            run_id = _chain(graph, base, tail, arm.transfer_chain, arm.transfer_steps, make_run, deps, pre_id)
        else:
            run_id = graph.add(Job(f"{base}/{fmt_steps(arm.transfer_steps)}{tail}", "train",
                                   **make_run(arm.transfer_steps), init_from=pre_id, deps=deps,
                                   steps=arm.transfer_steps))
    assert run_id is not None
    rollouts = {}
    for r in arm.rollouts:
        rollouts[r.kind] = add_rollout(graph, r, *((run_id, seed) if r.of == "run" else (pre_id, ps)))
    return {"run": run_id, "pretrain": pre_id, "rollouts": rollouts}


def add_rollout(graph: JobGraph, r: Rollout, run_id: str | None, seed: int) -> str:
    if run_id is None:
        raise ValueError(f"rollout {r.kind} of a missing run")
    params = "-".join(f"{k}{_v(round(v, 4) if isinstance(v, float) else v)}" for k, v in sorted(r.params.items()))
    steps = int(r.params.get("episodes", 1)) * 1000 if r.kind in ("goal", "evaluate", "evaluate-source") else \
        int(r.params.get("samples", 1)) * int(r.params.get("steps", 1))
    jid = f"rollouts/{r.kind}/{params or 'default'}/{run_id.removeprefix('runs/')}"
    return graph.add(Job(jid, "rollout", seed, rollout={"kind": r.kind, "run": run_id, "params": dict(r.params)},
                         deps=(run_id,), steps=steps))


def _keep(arm: Arm, tasks: tuple[str, ...] | None) -> bool:
    if not tasks:
        return True
    names = {short_task(task_id(t)) for t in tasks}
    return any(t is not None and short_task(task_id(t)) in names for t in (arm.target, arm.source, arm.panel))


LATER_FIELDS: dict[tuple[str, ...], Any] = {
    ("preset",): None,
    ("ppo", "group_lr"): {},
    ("method_kwargs", "period_unit"): "update",
    ("method_kwargs", "gating_start"): "uniform",
    ("method_kwargs", "macro_lambda"): None,
}
"""Run config fields added after manifests began to record each arm's fingerprint, with the value that keeps the
behaviour every run before them had. :func:`seed_items` leaves a field out while it holds that value, so an arm
run before the field existed keeps its fingerprint, and a sweep over other methods keeps it in the manifest
(without this, adding ``preset`` to TrainConfig dropped Scratch, Option-Critic and MLSH from results/standard's
manifest). A new field of TrainConfig or PPOConfig, or a new method kwarg the specs pass, that changes nothing at
its default belongs here: tests/experiments/test_jobs.py checks the arms whose runs did not change against the
fingerprints of every committed manifest."""


REMOVED_FIELDS: dict[tuple[str, ...], tuple[str, Any]] = {
    ("method_kwargs", name): (opt.method_kwarg_of, opt.kept) for name, opt in REMOVED_OPTIONS.items()
    if opt.method_kwarg_of is not None}
"""The counterpart of :data:`LATER_FIELDS`: run config fields removed since manifests began to record each arm's
fingerprint, each with the method whose pretraining configs held it and the value every one of them held (what
hatrl now always computes; :data:`~hatrl.policies.composite_config.REMOVED_OPTIONS`). :func:`seed_items` puts them
back into those configs, so an arm whose runs did not change keeps the fingerprint it was recorded with."""


def _as_fingerprinted(job: Job) -> dict[str, Any] | None:
    """``job``'s config as arms' fingerprints have always hashed it: less the :data:`LATER_FIELDS` at their old
    value, with the :data:`REMOVED_FIELDS` of its method's pretraining (not a transfer: its kwargs are others)."""
    config = _without_later_fields(job.config)
    if not isinstance(config, dict) or job.init_from is not None:
        return config
    for (section, name), (method, value) in REMOVED_FIELDS.items():
        if config.get("method") == method and isinstance(config.get(section), dict):
            config[section] = {**config[section], name: value}  # a copy: the job's own config stays as it is
    return config


def _without_later_fields(config: dict[str, Any] | None) -> dict[str, Any] | None:
    if not isinstance(config, dict):
        return config
    out = dict(config)
    for path, value in LATER_FIELDS.items():
        *parents, last = path
        node: Any = out
        for p in parents:
            if not isinstance(node.get(p), dict):
                break
            node[p] = node = dict(node[p])  # copies on the way down: the job's own config stays as it is
        else:
            if last in node and node[last] == value:
                del node[last]
    return out


def seed_items(graph: JobGraph, ids: dict[str, Any]) -> list[list[Any]]:
    """What one seed of an arm runs: every job id of it (run, pretraining, rollouts) with its config (as
    fingerprints hash it: less the :data:`LATER_FIELDS` at their old value, with the :data:`REMOVED_FIELDS`), source
    run and rollout parameters, not how it is obtained (a pretraining imported or trained is the same run)."""
    jids = sorted({ids["run"], ids.get("pretrain"), *ids.get("rollouts", {}).values()} - {None})
    return [[jid, _as_fingerprinted(j), j.init_from, j.extends, j.rollout]
            for jid in jids for j in (graph.jobs[jid],)]


def fingerprint_of(items_by_seed: Mapping[str, list[list[Any]]], seeds: Iterable[str]) -> str:
    """The fingerprint of the seeds ``seeds`` of an arm whose :func:`seed_items` are ``items_by_seed``."""
    items = [it for s in sorted(seeds) for it in items_by_seed[s]]
    return hashlib.sha256(json.dumps(items, sort_keys=True, default=str).encode()).hexdigest()[:16]


def series_fingerprint(graph: JobGraph, seeds: dict[str, dict[str, Any]]) -> str:
    """What one arm's runs are, as a short hash of its seeds' :func:`seed_items`. Two plans give an arm the same
    fingerprint exactly when they would run the same jobs; a plan with more seeds gives the same one over the
    seeds both have (:func:`fingerprint_of`), so an arm run with fewer seeds stays comparable."""
    return fingerprint_of({s: seed_items(graph, ids) for s, ids in seeds.items()}, seeds)


def plan(experiments: list[Experiment], scale: Scale, methods: tuple[str, ...] | None = None,
         tasks: tuple[str, ...] | None = None, graph: JobGraph | None = None) -> tuple[JobGraph, list[dict]]:
    """The job graph of ``experiments`` at ``scale`` and their manifests (what the report reads: for every
    arm, its panel, label, x and the job ids per seed)."""
    graph = graph if graph is not None else JobGraph()
    manifests = []
    if methods is not None:  # a variant of ours no selected experiment has would be dropped without a word
        offered = {m for exp in experiments for m in (*exp.methods, *exp.variants)}
        missing = [m for m in methods if m in VARIANT_METHODS and m not in offered]
        if missing:
            raise ConfigError(f"--methods {', '.join(missing)}: a variant of ours that "
                              f"{' and '.join(e.name for e in experiments)} does not run (variants run in: "
                              f"{', '.join(e.name for e in EXPERIMENTS.values() if e.variants) or 'none'}); drop it")
    for exp in experiments:
        keys = select_methods(exp, methods)
        arms = [a for a in exp.arms(scale, keys) if _keep(a, tasks)]
        if not arms:
            raise ConfigError(f"experiment {exp.name}: no arm left after --methods/--tasks filtering "
                              f"(it runs methods {', '.join(exp.methods)})")
        series = []
        for arm in arms:
            seeds = {str(s): add_arm(graph, arm, s, scale) for s in range(scale.seeds)}
            series.append({"panel": arm.panel, "label": arm.label, "method": arm.method.key,
                           "pretrain_method": arm.method.pretrain, "transfer_method": arm.method.transfer,
                           "source": arm.source, "target": arm.target, "x": arm.x,
                           "pretrain_steps": arm.pretrain_steps, "transfer_steps": arm.transfer_steps,
                           "seeds": seeds, "fingerprint": series_fingerprint(graph, seeds)})
        manifests.append({"experiment": exp.name, "section": exp.section or exp.name, "figure": exp.figure,
                          "title": exp.title,
                          "description": exp.description, "scale": dataclasses.asdict(scale),
                          "series": series})
    return graph, manifests
