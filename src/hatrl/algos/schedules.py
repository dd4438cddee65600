"""Which parameter groups an update trains. A method = a policy + one of these schedules.

A schedule maps the 0-based update index to the set of group names that train in that update; every other
group is frozen for the whole update (no gradient, no Adam moment or weight-decay change: bit-identical).
"""

from __future__ import annotations

from dataclasses import dataclass


class Schedule:
    """Base: train every group, always."""

    def trainable(self, update: int, groups: list[str]) -> set[str]:
        return set(groups)

    def phase(self, update: int) -> str:
        """A short label for progress.csv (``train/phase``)."""
        return "all"

    def trainable_step(self, update: int, step: int, steps_per_update: int, groups: list[str]) -> set[str]:
        """The groups that minibatch step ``step`` (0-based, of ``steps_per_update``) of update ``update``
        trains: by default the update's (:meth:`trainable`). A schedule that alternates inside an update says
        otherwise; what :meth:`trainable` returns for it is then every group that trains at some step."""
        return self.trainable(update, groups)

    def update_phases(self, update: int, steps_per_update: int, groups: list[str]) -> list[set[str]]:
        """The distinct sets of groups the steps of update ``update`` train (one for a per-update schedule)."""
        return [self.trainable(update, groups)]

    def reset_groups(self, update: int) -> set[str]:
        """Groups to re-initialize (parameters and Adam state) before update ``update`` — before its rollout, so
        that the rollout is collected by the fresh parameters (e.g. MLSH's master at every new task sample).
        Default: none."""
        return set()


@dataclass(frozen=True)
class Fixed(Schedule):
    """Always train exactly ``groups`` (e.g. MCP transfer: gating and critic, primitives frozen)."""

    groups: tuple[str, ...]

    def trainable(self, update: int, groups: list[str]) -> set[str]:
        missing = set(self.groups) - set(groups)
        if missing:
            raise ValueError(f"schedule names groups {sorted(missing)} that the policy lacks ({groups})")
        return set(self.groups)

    def phase(self, update: int) -> str:
        return "+".join(self.groups)


@dataclass(frozen=True)
class Alternating(Schedule):
    """Cycle through ``phases`` (tuples of group names), ``period`` units each (HAT's transfer).

    E.g. ``Alternating(period=P, phases=(("gating", "critic"), ("primitives", "critic")))`` trains the gating for
    P updates with the primitives frozen, then the primitives for P updates with the gating frozen, and so on.
    ``unit="step"`` counts minibatch gradient steps instead (the paper's wording: "the number of the gradient
    steps before switching"): the phases then alternate inside an update, over the same on-policy batch, the
    count running on across updates (step ``j`` of update ``u`` is step ``u * steps_per_update + j``).
    """

    period: int
    phases: tuple[tuple[str, ...], ...]
    names: tuple[str, ...] = ()
    unit: str = "update"

    def __post_init__(self) -> None:
        if self.unit not in ("update", "step"):
            raise ValueError(f"unit must be 'update' or 'step', got {self.unit!r}")
        if self.period < 1:
            raise ValueError(f"period must be >= 1 {self.unit}, got {self.period}")
        if not self.phases:
            raise ValueError("Alternating needs at least one phase")

    def index(self, update: int) -> int:
        return (update // self.period) % len(self.phases)

    def _check(self, chosen: set[str], groups: list[str]) -> set[str]:
        missing = chosen - set(groups)
        if missing:
            raise ValueError(f"schedule names groups {sorted(missing)} that the policy lacks ({groups})")
        return chosen

    def trainable(self, update: int, groups: list[str]) -> set[str]:
        if self.unit == "step":  # every group that trains at some step
            return self._check({g for ph in self.phases for g in ph}, groups)
        return self._check(set(self.phases[self.index(update)]), groups)

    def trainable_step(self, update: int, step: int, steps_per_update: int, groups: list[str]) -> set[str]:
        if self.unit == "update":
            return self.trainable(update, groups)
        return self._check(set(self.phases[self.index(update * steps_per_update + step)]), groups)

    def update_phases(self, update: int, steps_per_update: int, groups: list[str]) -> list[set[str]]:
        if self.unit == "update":
            return [self.trainable(update, groups)]
        idx = sorted({self.index(update * steps_per_update + j) for j in range(steps_per_update)})
        return [self._check(set(self.phases[i]), groups) for i in idx]

    def phase(self, update: int) -> str:
        if self.unit == "step":
            return "steps"
        i = self.index(update)
        return self.names[i] if self.names else "+".join(self.phases[i])
