"""The settings of the MCP/HAT composite policy (:class:`~hatrl.policies.mcp.MCPPolicy`): one frozen, validated
dataclass, :class:`CompositeConfig`, whose field names are the keys of a run's ``policy_kwargs`` (and HAT's
regularizer keys, which reach it from ``method_kwargs``): ``CompositeConfig(**policy_kwargs)``.

Sizes. Five network sizes come from a preset (:data:`PRESETS`) unless given. ``preset="mcp"`` is MCP's
architecture (Peng et al. 2019, Fig. 3): trunk ``512 -> 256``, a ``256`` branch per primitive; gating encoders
``512 -> 256`` for the state and for the goal, concatenated, ``256``. The default preset is smaller: trunk
``256 -> 256``, each primitive's branch just its linear output layer (so every primitive is a linear map of 256
shared features), gating one ``256 -> 256`` MLP on ``(s, g)``: in HAT pretraining on AntContinuousGoal it learned
as fast as the MCP sizes (``benchmarks/results/hat_transfer_ant.md``) at about half their training cost per step
(``benchmarks/results/hat_cost.md``), while 64- and 128-wide networks, cheaper still, learned clearly slower (the
same files).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from hatrl.algos.regularizers import DEFAULT_KL_MAX, DEFAULT_UR_MODE, URMode, check_coefficients
from hatrl.config import doc_field
from hatrl.distributions import COMPOSITE_MAX_LOG_STD
from hatrl.policies.networks import check_activation, check_hidden

#: Network size presets (:attr:`CompositeConfig.preset`; sizes given explicitly override them). ``"default"``:
#: see the module docstring for the measurement behind it. ``"mcp"``: MCP's own sizes (Peng et al. 2019, Fig. 3).
PRESETS: dict[str, dict[str, tuple[int, ...]]] = {
    "default": {"primitive_trunk": (256, 256), "primitive_branch": (), "gating_state_hidden": (),
                "gating_goal_hidden": (), "gating_hidden": (256, 256)},
    "mcp": {"primitive_trunk": (512, 256), "primitive_branch": (256,), "gating_state_hidden": (512, 256),
            "gating_goal_hidden": (512, 256), "gating_hidden": (256,)},
}
DEFAULT_SIZES = PRESETS["default"]
MCP_SIZES = PRESETS["mcp"]
PRESET_SIZES = tuple(DEFAULT_SIZES)
"""The names of the sizes a preset sets."""


@dataclass(frozen=True)
class RemovedOption:
    """A setting the composite once had, removed after calibration measured its other values no better than what
    the composite now always computes."""

    kept: object
    """The value that computed what the composite computes now (the option's default)."""
    computes: str
    """What the composite computes now."""
    page: str
    """The decision page with what the option did and what it measured."""
    method_kwarg_of: str | None = None
    """The method whose ``--method-kwargs`` took it (HAT's regularizer settings reach the composite from there),
    which recorded it at :attr:`kept` in every pretraining's config; None: a ``policy_kwargs`` key only."""


_OPTIONS_PAGE = "docs/decisions/composite-options.md"
REMOVED_OPTIONS: dict[str, RemovedOption] = {
    "gating_std_grad": RemovedOption(True, "the exact gradient", _OPTIONS_PAGE),
    "log_std_mean_grad": RemovedOption(True, "the exact gradient", _OPTIONS_PAGE),
    "gating_temperature": RemovedOption(1.0, "MCP's gating", _OPTIONS_PAGE),
    "dr_std_grad": RemovedOption(True, "DR's gradient on the primitives' means and stds (the KL's own)",
                                 "docs/decisions/hat-regularizers.md", method_kwarg_of="hat"),
}
"""Options the composite once had, by name. A run config that names one is rejected with what the composite
computes instead and where the measurements are (:func:`check_removed_options`) rather than as an unknown key;
``tools/restamp_removed_options.py`` drops one at its :attr:`~RemovedOption.kept` value from run directories made
with it."""


def check_removed_options(kwargs: dict[str, object], method: str | None = None) -> None:
    """Raise a TypeError (what :class:`CompositeConfig` raises for an unknown key) if ``kwargs`` name one of
    :data:`REMOVED_OPTIONS`: that it was removed, what is computed instead, where its measurements are, and how to
    fix the config. ``kwargs``: a run's ``policy_kwargs`` (every removed option was a field of the composite), or
    with ``method`` that method's ``method_kwargs`` (the options it took from them)."""
    removed = [(n, o) for n, o in REMOVED_OPTIONS.items() if n in kwargs and method in (None, o.method_kwarg_of)]
    if removed:
        raise TypeError("; ".join(f"{n}: removed (hatrl always computes {o.computes}, what {n}={json.dumps(o.kept)} "
                                  f"did; its other values measured no better: {o.page})" for n, o in removed)
                        + ". Delete it from the config; a run directory made with it: python "
                          "tools/restamp_removed_options.py RUN_DIR")


@dataclass(frozen=True)
class CompositeConfig:
    """Every setting of :class:`~hatrl.policies.mcp.MCPPolicy`; each field's documentation is its
    ``metadata["help"]``. Validated at construction (a ValueError that names the fix; a TypeError for an unknown
    key). Size lists are stored as tuples; :attr:`sizes` resolves the preset's."""

    preset: str = doc_field("default", "where the five sizes below come from when not given: ``\"default\"`` or "
                                       "``\"mcp\"`` (:data:`PRESETS`; see the module docstring)")
    n_primitives: int = doc_field(8, "``k`` (8 as in MCP and HAT)")
    primitive_trunk: tuple[int, ...] | None = doc_field(
        None, "shared primitive trunk sizes (default 256, 256; MCP: 512, 256)")
    primitive_branch: tuple[int, ...] | None = doc_field(
        None, "hidden sizes of each primitive's branch (default none: each primitive's branch is its own linear "
              "mean and log-std output layer on the trunk; MCP: 256)")
    gating_state_hidden: tuple[int, ...] | None = doc_field(
        None, "gating's state encoder (default none; MCP: 512, 256)")
    gating_goal_hidden: tuple[int, ...] | None = doc_field(
        None, "gating's goal encoder (default none; MCP: 512, 256). With neither encoder the gating is one MLP on "
              "the concatenated ``(s, g)``")
    gating_hidden: tuple[int, ...] | None = doc_field(
        None, "gating layers after the concatenation (default 256, 256; MCP: 256)")
    critic_hidden: tuple[int, ...] = doc_field(
        (64, 64), "critic sizes (64, 64: the flat baseline's, so only the actor differs between methods)")
    activation: str = doc_field(
        "relu", "primitives and gating (MCP, Fig. 3: \"ReLU activation is used for all hidden units\")")
    critic_activation: str = doc_field("tanh", "critic (tanh, as the flat baseline)")
    log_std_min: float = doc_field(
        -4.0, "lower bound of every primitive's log-std: ``-4`` (std 0.018, ~1% of a ``[-1, 1]`` action box: as "
              "precise as a primitive needs). The bounds are what keeps a maximized KL from collapsing a std to 0")
    log_std_max: float = doc_field(
        1.0, "upper bound of every primitive's log-std: ``1`` (std 2.7: as broad as exploration needs)")
    log_std_init: float = doc_field(
        0.0, "every primitive's initial log-std (0: unit std, as the flat baseline; with 8 weights at 0.5 the "
             "composite then starts at std 0.5)")
    composite_log_std_max: float | None = doc_field(
        COMPOSITE_MAX_LOG_STD, "cap on the composite's log-std when all gates close "
                               "(:data:`hatrl.distributions.COMPOSITE_MAX_LOG_STD`; ``None``: no cap)")
    mean_init_gain: float = doc_field(
        0.01, "orthogonal gain of the primitives' output layer (0.01: near-zero initial means, the PPO practice of "
              "Andrychowicz et al. 2021)")
    alpha: float = doc_field(
        0.0, "HAT's DR coefficient (:mod:`hatrl.algos.regularizers`). ``alpha = beta = 0`` (the default: the "
             "regularizers off) is MCP's own pretraining, and the setting for transfer (J_RL only); HAT's values "
             "are the ``hat`` method's (:mod:`hatrl.methods.hat`). The policy keeps it as a plain attribute: a "
             "schedule may change it between phases")
    beta: float = doc_field(0.0, "HAT's UR coefficient; as ``alpha``")
    kl_max: float | None = doc_field(
        DEFAULT_KL_MAX, "DR's bound per action dimension (nats; ``None``: unbounded), defined in "
                        ":mod:`hatrl.algos.regularizers`")
    ur_mode: URMode = doc_field(DEFAULT_UR_MODE, "UR's measure, defined in :mod:`hatrl.algos.regularizers`")
    state_dependent_std: bool = doc_field(
        True, "whether each primitive's log-std is a function of the state (an output of its branch, as MCP's) or "
              "one parameter per primitive and action dimension (as the flat baseline's)")
    gating_init_weight: float = doc_field(
        0.5, "every gate's initial weight (the head's output bias is its logit; 0.5: MCP's sigmoid(0)). The "
             "composite's precision is ``sum_i w_i / sigma_i^2``, so gates that start below 1 can shrink the "
             "composite's noise by opening, much faster than a log-std parameter moves; gates that start near 1 "
             "leave the noise to the primitives' log-stds")
    gating_init_weights: tuple[float, ...] | None = doc_field(
        None, "each gate's initial weight, one per primitive (``None``: every gate at ``gating_init_weight``): "
              "the head's output bias starts at their logits, at construction and when a transfer re-initializes "
              "the gating. For a transfer that starts its fresh gating at the source gating's average blend "
              "(the mean of its logged ``hat/weight_i``) instead of a uniform one, every other weight of the "
              "gating still fresh. ``gating_init_weight`` keeps its other role, the normalized gates' sum "
              "``k * gating_init_weight``")
    gating_normalized: bool = doc_field(
        False, "whether the composite reads the gates rescaled to a fixed sum, ``k * gating_init_weight`` "
               "(``True``), instead of as they are (``False``, MCP's rule). Rescaled, the gates set only how the "
               "primitives are mixed, not how sharp their product is: ``pi ~ prod_i pi_i^(s w_i / sum w)``, the "
               "composite's mean unchanged (it depends on the gates' ratios only), its precision ``s sum_i (w_i / "
               "sum w) / sigma_i^2``. The gradient stays exact, and neither saturating all gates (the exact "
               "gradient's failure) nor closing them all changes the composite's noise. It equals MCP's rule at "
               "initialization, when every gate is at ``gating_init_weight``. UR and the logged weights use the "
               "gates as they are")
    gating_init_gain: float = doc_field(
        0.01, "orthogonal gain of the gating's output layer, at construction and when "
              ":meth:`~hatrl.policies.mcp.MCPPolicy.reset_gating` re-initializes it for transfer. ``0.01`` "
              "(default, the PPO practice for output layers): every gate starts at ``gating_init_weight`` whatever "
              "the state and goal. Together with near-zero primitive means (``mean_init_gain``) that start is "
              "symmetric: every primitive gets the same gradient (each is weighted by the same gate), so they stay "
              "alike, and the gating's own gradient, through the differences of the primitives' means, is near "
              "zero. The composite then learns as a goal-blind policy until DR's push and the initial noise break "
              "the symmetry. A gain near ``1`` starts the gates varying with ``(s, g)`` (logits of std ~1 around "
              "their bias), so each primitive is trained most on the goals where its gate is open and the "
              "primitives specialize from the first update")
    state_key: str = doc_field("state", "the Dict observation's state key (the primitives read only this entry)")
    goal_key: str = doc_field("goal", "the Dict observation's goal key (read by the gating and the critic)")

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.n_primitives < 1:
            raise ValueError(f"n_primitives must be >= 1, got {self.n_primitives}")
        if not self.log_std_min < self.log_std_init < self.log_std_max:
            raise ValueError(f"need log_std_min < log_std_init < log_std_max, got "
                             f"{self.log_std_min}, {self.log_std_init}, {self.log_std_max}")
        check_coefficients(self.alpha, self.beta, self.kl_max)
        for name in ("state_dependent_std", "gating_normalized"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not (isinstance(self.gating_init_gain, int | float) and 0.0 <= self.gating_init_gain <= 10.0):
            raise ValueError(f"gating_init_gain must lie in [0, 10] (the orthogonal gain of the gating's output "
                             f"layer), got {self.gating_init_gain!r}")
        if not (isinstance(self.gating_init_weight, int | float) and 0.0 < self.gating_init_weight < 1.0):
            raise ValueError(f"gating_init_weight must lie in (0, 1) (every gate's initial sigmoid output), got "
                             f"{self.gating_init_weight!r}")
        if self.gating_init_weights is not None:
            w = self.gating_init_weights
            if (isinstance(w, str | bytes) or not hasattr(w, "__len__") or len(w) != self.n_primitives
                    or not all(isinstance(x, int | float) and not isinstance(x, bool) and 0.0 < x < 1.0
                               for x in w)):
                raise ValueError(f"gating_init_weights must be a list of {self.n_primitives} weights (one per "
                                 f"primitive, n_primitives), each in (0, 1), got {w!r}; leave it out (null) to "
                                 "start every gate at gating_init_weight")
            object.__setattr__(self, "gating_init_weights", tuple(float(x) for x in w))
        check_activation(self.activation)
        check_activation(self.critic_activation)
        for name in (*PRESET_SIZES, "critic_hidden"):
            v = getattr(self, name)
            if v is not None:
                check_hidden(v, name)
                object.__setattr__(self, name, tuple(v))  # JSON gives lists

    @property
    def sizes(self) -> dict[str, tuple[int, ...]]:
        """The five preset sizes, resolved: each as given, or the preset's."""
        given = {name: getattr(self, name) for name in PRESET_SIZES}
        return {name: v if v is not None else PRESETS[self.preset][name] for name, v in given.items()}
