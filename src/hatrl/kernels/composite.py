"""The MCP/HAT composite policy's fast path (:class:`~hatrl.policies.mcp.MCPPolicy`): inference and the
closed-form gradient of its training loss.

The training loss is PPO's on the composite's log-density and entropy plus HAT's ``-alpha DR - beta UR``. With
``lp_i = log w_i - 2 l_i`` (primitive ``i``'s log-precision, per action dimension), ``p = softmax_i(lp)``, the
composite's ``mean = sum_i p_i mu_i`` and ``L = logsumexp_i(lp)`` (floored by ``logaddexp(L, -2 max_log_std)``:
``L'``), ``log_std = -L' / 2``, and ``z = (a - mean) / std``:

    d log N / d mean = z / std,        d log N / d log_std = z^2 - 1,        d entropy / d log_std = 1,
    d L' / d L = exp(L - L'),           d mean / d mu_i = p_i,
    d lp_i = p_i ((mu_i - mean) d mean + d L),      d log w_i = sum_a d lp_i,     d l_i = -2 d lp_i,

then ``log w = logsigmoid(logits)`` (d logits = (1 - w) d log w), ``l = tanh(pre) h + c`` (d pre = h (1 - tanh^2)
d l), and the networks' backward passes (:mod:`hatrl.kernels.nets`). DR's and UR's gradients are
:func:`~hatrl.kernels.losses.diversity_grads` and :func:`~hatrl.kernels.losses.utilization_grads`.
Everything is computed primitive-major (``[k, B, A]``), as the torch path.
"""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
import torch
from torch import Tensor, nn

from hatrl.kernels.base import LossGrads, NumpyObs, PolicyKernels
from hatrl.kernels.losses import diversity_grads, utilization_grads
from hatrl.kernels.nets import ACTIVATION_GRADS, Chain, NumpyBatchedMLP, NumpyMLP, SideBySideNumpy
from hatrl.policies.base import Policy, PolicyStep
from hatrl.policies.mcp import MCPPolicy


class CompositeKernels(PolicyKernels):
    """:class:`MCPPolicy` in numpy: :meth:`act`, :meth:`value` and :meth:`loss_grads` (module docstring)."""

    grad_modes = ("numpy",)

    def __init__(self, policy: MCPPolicy) -> None:
        self.policy = policy
        prim, gating = policy.primitives, policy.gating
        self.trunk, self.branch = NumpyMLP(prim["trunk"]), NumpyBatchedMLP(prim["branch"])
        self.g_state, self.g_head = NumpyMLP(gating["state"]), NumpyMLP(gating["head"])
        self.g_goal = NumpyMLP(gating["goal"]) if "goal" in gating else None
        self.critic = NumpyMLP(policy.critic)
        self._half = 0.5 * (policy.log_std_max - policy.log_std_min)
        self._offset = policy.log_std_min + self._half
        self.side_by_side = self._side_by_side_net()

    @staticmethod
    def applies(policy: Policy) -> bool:
        cls = type(policy)
        return (isinstance(policy, MCPPolicy)
                and all(getattr(cls, m) is getattr(MCPPolicy, m)
                        for m in ("act", "value", "evaluate", "auxiliary_loss", "_forward", "primitive_params",
                                  "gating_logits", "composite_log_weights"))
                and all(net.act in ACTIVATION_GRADS for net in (policy.primitives["trunk"], policy.critic,
                                                                *policy.gating.values()))
                and all(q.dtype == torch.float32 and q.device.type == "cpu" for q in policy.parameters()))

    # ---- the forward pieces ----

    def _split(self, obs: NumpyObs) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """``(state [B, S], goal [B, G] or None, cat(state, goal))``."""
        pol = self.policy
        if pol._dict_obs != isinstance(obs, dict):
            raise TypeError(f"MCPPolicy was built for a {'Dict' if pol._dict_obs else 'Box'} observation "
                            f"space, got a {type(obs).__name__}")
        if isinstance(obs, dict):
            s = obs[pol.state_key]
            s = s.reshape(s.shape[0], -1)
            g = obs[pol.goal_key].reshape(s.shape[0], -1) if pol.goal_dim else None
        else:
            s, g = obs.reshape(obs.shape[0], -1), None
        return s, g, (s if g is None else np.concatenate([s, g], axis=-1))

    def _prim_log_std(self, out: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(mu [k, B, A], tanh of the log-std's pre-activation, log_std)``, the last two ``[k, B, A]``
        (state-dependent) or ``[k, 1, A]`` (one parameter per primitive and dimension)."""
        pol, a = self.policy, self.policy.action_dim
        if pol.state_dependent_std:
            mu, th = out[..., :a], np.tanh(out[..., a:])
        else:
            mu, th = out, np.tanh(pol.primitives["log_std"].pre.detach().numpy().transpose(0, 2, 1))
        return mu, th, th * self._half + self._offset

    def _gating(self, s: np.ndarray, g: np.ndarray | None, sg: np.ndarray) -> tuple[np.ndarray, list]:
        """``(logits [B, k], what the backward needs)``: the head's output."""
        if g is None:
            enc, e_in = self.g_state.forward_keep(s)
            out, h_in = self.g_head.forward_keep(enc)
            keep = [h_in, enc, e_in]
        elif self.policy._gating_reads_concat:
            out, h_in = self.g_head.forward_keep(sg)
            keep = [h_in]
        else:
            es, es_in = self.g_state.forward_keep(s)
            eg, eg_in = self.g_goal.forward_keep(g)
            out, h_in = self.g_head.forward_keep(np.concatenate([es, eg], axis=-1))
            keep = [h_in, es, es_in, eg, eg_in]
        return out, keep

    def _gating_backward(self, keep: list, logits: np.ndarray, d_logits: np.ndarray,
                         grads: dict[nn.Parameter, np.ndarray]) -> None:
        if len(keep) == 1:
            self.g_head.backward(keep[0], logits, d_logits, grads)
        elif len(keep) == 3:
            h_in, enc, e_in = keep
            self.g_state.backward(e_in, enc, self.g_head.backward(h_in, logits, d_logits, grads, input_grad=True),
                                  grads)
        else:
            h_in, es, es_in, eg, eg_in = keep
            d_cat = self.g_head.backward(h_in, logits, d_logits, grads, input_grad=True)
            self.g_state.backward(es_in, es, d_cat[:, :es.shape[1]], grads)
            self.g_goal.backward(eg_in, eg, d_cat[:, es.shape[1]:], grads)

    def _composite(self, mu: np.ndarray, prim_log_std: np.ndarray, log_w: np.ndarray, grads: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(mean [B, A], log_std [B, A], p [k, B, A], d L' / d L)`` of
        :func:`hatrl.distributions.composite_gaussian_log_w`, in the same log-space form (``p``: the softmax
        over the primitives' log-precisions, what the mean's weights are); the last two None without ``grads``
        (acting needs neither)."""
        log_prec = log_w.T[:, :, None] - 2.0 * prim_log_std  # [k, B, A]: log(w_i / sigma_i^2)
        top = log_prec.max(0)
        e = np.exp(log_prec - top)
        total = e.sum(0)
        mean = (e * mu).sum(0) / total
        log_precision = top + np.log(total)
        factor = np.float32(1.0)
        if self.policy.composite_log_std_max is not None:
            floored = np.logaddexp(log_precision, np.float32(-2.0 * self.policy.composite_log_std_max))
            factor = np.exp(log_precision - floored) if grads else None
            log_precision = floored
        log_std = (-0.5 * log_precision).astype(np.float32, copy=False)
        return (mean, log_std, e / total, factor) if grads else (mean, log_std, None, None)

    def _composite_log_weights(self, log_w: np.ndarray) -> np.ndarray:
        """:meth:`MCPPolicy.composite_log_weights`."""
        if not self.policy.gating_normalized:
            return log_w
        top = log_w.max(1, keepdims=True)
        lse = top + np.log(np.exp(log_w - top).sum(1, keepdims=True))
        return log_w - lse + np.float32(self.policy._log_gate_sum)

    # ---- the interface ----

    def _side_by_side_net(self) -> SideBySideNumpy | None:
        """The primitives, the gating head and the critic as one side-by-side network on ``cat(state, goal)``
        (:class:`SideBySideNumpy`; the primitives read the state's columns), for :meth:`act`: where the gating head
        reads the state and goal themselves (no encoders), the primitives' branch is one layer, and the three
        networks have one depth and activation (the default shapes). None otherwise: :meth:`act` then runs them
        one by one. Its output per state: the branch's ``k * D`` outputs (k-major), the ``k`` gating logits, the
        value; :attr:`SideBySideNumpy.derived` is a state-independent log-std ``[k, 1, A]``. Like the other
        numpy networks here, it reads the modules the policy had when these kernels were made."""
        pol = self.policy
        gating, prim = pol.gating, pol.primitives
        reads_all = pol._gating_reads_concat or (not pol.goal_dim and not gating["state"].layers)
        if not reads_all or len(prim["branch"].weights) != 1:
            return None
        tensors, derive = [], None
        if not pol.state_dependent_std:
            tensors = [prim["log_std"].pre]
            derive = lambda t: np.tanh(t[0].transpose(0, 2, 1)) * self._half + self._offset  # noqa: E731
        try:
            return SideBySideNumpy([Chain(prim["trunk"], prim["branch"]), Chain(gating["head"]), Chain(pol.critic)],
                                   tensors, derive, columns=[slice(0, pol.state_dim), None, None])
        except ValueError:  # another depth or activation: the networks one by one
            return None

    def act(self, obs: NumpyObs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        """:meth:`MCPPolicy.act`: the same composite, computed in the same log-space form, and the same draws
        from torch's generator."""
        pol = self.policy
        s, g, sg = self._split(obs)
        net = self.side_by_side
        if net is not None:
            out = net(sg)
            b, k, a = s.shape[0], pol.n_primitives, pol.action_dim
            d = out.shape[1] - k - 1  # k * D: the branch's outputs
            branch = out[:, :d].reshape(b, k, d // k).transpose(1, 0, 2)  # [k, B, D]
            if pol.state_dependent_std:
                mu, prim_log_std = branch[..., :a], np.tanh(branch[..., a:]) * self._half + self._offset
            else:
                mu, prim_log_std = branch, net.derived
            logits, value = out[:, d:d + k], out[:, d + k].copy()
        else:
            mu, _, prim_log_std = self._prim_log_std(self.branch.forward(self.trunk.forward(s)))  # [k, B, A]
            logits, _ = self._gating(s, g, sg)
            value = self.critic.forward(sg)[:, 0]
        log_w = -np.logaddexp(0.0, -logits)  # logsigmoid, exact where sigmoid underflows
        mean, log_std, _, _ = self._composite(mu, prim_log_std, self._composite_log_weights(log_w), grads=False)
        extras = {"weights": torch.from_numpy(np.exp(log_w).astype(np.float32, copy=False))}
        if deterministic:
            actions, log_prob = mean, -pol._log_prob_const - log_std.sum(-1)
        else:
            eps = torch.randn(mean.shape).numpy()
            actions = mean + eps * np.exp(log_std)
            log_prob = -pol._log_prob_const - (log_std + 0.5 * eps * eps).sum(-1)
        return PolicyStep(torch.from_numpy(actions.astype(np.float32, copy=False)),
                          torch.from_numpy(log_prob.astype(np.float32, copy=False)), torch.from_numpy(value),
                          extras=extras)

    def value(self, obs: NumpyObs, state: dict[str, Tensor]) -> np.ndarray:
        return self.critic.forward(self._split(obs)[2])[:, 0]

    def loss_grads(self, obs: NumpyObs, actions: np.ndarray, extras: dict[str, np.ndarray], loss: LossGrads,
                   grads: dict[nn.Parameter, np.ndarray], trainable: Collection[str]) -> tuple[float, dict[str, float]]:
        """:meth:`MCPPolicy.evaluate`, the PPO loss, :meth:`MCPPolicy.auxiliary_loss` and the backward pass (see
        the module docstring); only the groups in ``trainable`` are backpropagated into."""
        pol = self.policy
        s, g, sg = self._split(obs)
        k = pol.n_primitives
        h, t_in = self.trunk.forward_keep(s)
        out, b_in = self.branch.forward_keep(h)  # [k, B, D]
        mu, th, prim_log_std = self._prim_log_std(out)
        logits, g_keep = self._gating(s, g, sg)
        log_w = -np.logaddexp(np.float32(0.0), -logits)
        w = np.exp(log_w)
        mean, log_std, p, factor = self._composite(mu, prim_log_std, self._composite_log_weights(log_w))
        inv_std = np.exp(-log_std)
        z = (actions - mean) * inv_std
        log_prob = -(0.5 * (z * z) + log_std).sum(-1) - np.float32(pol._log_prob_const)
        entropy = log_std.sum(-1) + np.float32(pol._entropy_const)
        value, c_in = self.critic.forward_keep(sg)
        total, metrics, d_lp, d_ent, d_v = loss(log_prob, entropy, value[:, 0])

        # HAT's regularizers: DR on the primitives [k, A * B] (columns in any order), UR on the weights
        b = s.shape[0]
        ls_full = np.broadcast_to(prim_log_std, mu.shape)
        alpha, beta = pol.alpha, pol.beta
        if k >= 2:
            dr, raw, above, g_m, g_l = diversity_grads(
                np.ascontiguousarray(mu).reshape(k, -1), np.ascontiguousarray(ls_full).reshape(k, -1),
                pol.kl_max, b, grad=alpha > 0)
        else:
            dr = raw = above = 0.0
            g_m = g_l = None
        ur, d_ur = utilization_grads(w, pol.ur_mode, grad=beta > 0)
        dr_loss = -alpha * dr if alpha > 0 else 0.0
        ur_loss = -beta * ur if beta > 0 else 0.0
        metrics = {**metrics, "hat/pairwise_kl": raw, "hat/dr": dr, "hat/dr_above_bound": above,
                   "hat/dr_loss": dr_loss, "hat/ur": ur, "hat/ur_loss": ur_loss,
                   "hat/log_std_min": float(prim_log_std.min()), "hat/log_std_max": float(prim_log_std.max()),
                   "hat/mean_abs_max": float(np.abs(mu).max())}
        total = total + dr_loss + ur_loss

        if "critic" in trainable:
            self.critic.backward(c_in, value, d_v[:, None], grads)
        train_prim, train_gate = "primitives" in trainable, "gating" in trainable
        if not (train_prim or train_gate):
            return total, metrics
        d_mean = (d_lp[:, None] * z) * inv_std  # [B, A]
        d_big_l = (-0.5 * (d_lp[:, None] * (z * z - 1.0) + d_ent[:, None])) * factor  # d loss / d L
        d_log_prec = p * ((mu - mean) * d_mean + d_big_l)  # [k, B, A]
        if train_gate:
            d_log_w = d_log_prec.sum(2).T  # [B, k]
            if pol.gating_normalized:  # through log w - logsumexp(log w) + const
                q = w / w.sum(1, keepdims=True)
                d_log_w = d_log_w - q * d_log_w.sum(1, keepdims=True)
            if d_ur is not None:
                d_log_w = d_log_w - np.float32(beta) * d_ur * w  # w = exp(log w)
            self._gating_backward(g_keep, logits, d_log_w * (1.0 - w), grads)
        if train_prim:
            d_mu = p * d_mean
            d_ls = -2.0 * d_log_prec
            if g_m is not None and g_l is not None:  # DR's gradient (none without alpha)
                d_mu = d_mu - np.float32(alpha) * g_m.reshape(mu.shape)
                d_ls = d_ls - np.float32(alpha) * g_l.reshape(mu.shape)
            d_pre = d_ls * (self._half * (1.0 - th * th))
            if pol.state_dependent_std:
                d_out = np.concatenate([d_mu, d_pre], axis=-1)
            else:
                d_out = d_mu
                grads[pol.primitives["log_std"].pre][:] = d_pre.sum(1)[:, :, None]
            d_h = self.branch.backward(b_in, d_out.astype(np.float32, copy=False), grads,
                                       input_grad=len(t_in) > 0)
            self.trunk.backward(t_in, h, d_h, grads)
        return total, metrics
