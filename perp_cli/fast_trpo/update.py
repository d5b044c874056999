"""perp's own TRPO update (``update = "fast"``, design §4.6): sb3-contrib's algorithm with
its two costs taken out, for the twin, where the update and not the simulator sets the pace.

sb3-contrib's ``TRPO.train`` spends, per update of 2,000 decisions (the PCP at δ = 1), about
0.15 s in Hessian-vector products (autograd's double backward through the KL, once per
parameter tensor and 16 times per update) and 0.25 s in the critic's 160 Adam steps (SB3's
minibatch sampling and Adam's per-tensor Python loop); the twin collects those decisions in
about 0.06 s with 128 rings. This update computes the same quantities another way:

- **The KL's Hessian is the Fisher matrix.** The conjugate gradient runs at the old
  parameters, where the mean KL's gradient is zero and its Hessian is exactly the policy's
  Fisher matrix, ``1/N Σ Jᵢᵀ Mᵢ Jᵢ``: ``Jᵢ`` the Jacobian of sample i's network output and
  ``Mᵢ`` the distribution's Fisher metric on it (``diag(p) − ppᵀ`` for the PCP's categorical
  logits, ``diag(1/σ²)`` for a Gaussian mean, 2 per log σ). One forward- and one
  reverse-mode pass through the actor's MLP, written out on activations cached once per
  update, replace each double backward.
- **The gradients and the line search** use the same written-out MLP.
- **The critic** takes the same epochs, the same minibatches (the same numpy permutations
  as SB3's buffer) and the same Adam steps, in one compiled call (``critic.py``).

The same hyperparameters and random draws (the CG's torch noise, the permutations) in the
same order, so the same algorithm: ``tests/fast_trpo/test_fast_trpo.py`` holds every
parameter's step to sb3-contrib's on one real batch. Not the same bits: float32 sums in
another order, so a training drifts apart from sb3-contrib's over iterations, and "fast" is
its own artifact id.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import TRPO
from sb3_contrib.common.utils import conjugate_gradient_solver
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import explained_variance
from torch import nn
from torch.nn import functional as F


class _Layers:
    """An MLP (the actor's ``mlp_extractor.policy_net`` then ``action_net``, the critic's
    ``value_net`` pair) as (linear, activation) pairs, with its forward pass,
    Jacobian-vector product and vector-Jacobian product written out for tanh and ReLU."""

    def __init__(self, modules) -> None:
        self.layers: list[tuple[nn.Linear, str | None]] = []
        for module in modules:
            if isinstance(module, nn.Linear):
                self.layers.append((module, None))
            elif isinstance(module, nn.Tanh | nn.ReLU) and self.layers and not self.layers[-1][1]:
                linear, _ = self.layers[-1]
                self.layers[-1] = (linear, "tanh" if isinstance(module, nn.Tanh) else "relu")
            else:
                raise TypeError(
                    f"update 'fast' handles an MLP of Linear, Tanh and ReLU layers, not "
                    f"{type(module).__name__}: use update 'sb3-contrib'."
                )

    def forward(self, x: th.Tensor, cache: list | None = None) -> th.Tensor:
        """The network's output; with ``cache``, each layer's input and its activation's
        slope."""
        a = x
        for linear, activation in self.layers:
            z = F.linear(a, linear.weight, linear.bias)
            slope = None
            if activation == "tanh":
                y = th.tanh(z)
                slope = 1.0 - y * y
            elif activation == "relu":
                y = th.relu(z)
                slope = (z > 0).to(z.dtype)
            else:
                y = z
            if cache is not None:
                cache.append((a, slope))
            a = y
        return a

    def jvp(self, cache: list, direction: list[tuple[th.Tensor, th.Tensor]]) -> th.Tensor:
        """d(output) for a step (dW, db) of every layer, at the cached activations."""
        da = None
        for (linear, _), (a, slope), (dw, db) in zip(self.layers, cache, direction, strict=True):
            dz = F.linear(a, dw, db)
            if da is not None:
                dz.addmm_(da, linear.weight.t())
            da = dz if slope is None else dz.mul_(slope)
        return da

    def vjp(self, cache: list, g: th.Tensor) -> list[tuple[th.Tensor, th.Tensor]]:
        """(dW, db) of every layer for an output gradient ``g``, at the cached activations
        (``g`` is consumed: updated in place)."""
        grads = []
        for (linear, _), (a, slope) in zip(reversed(self.layers), reversed(cache), strict=True):
            gz = g if slope is None else g.mul_(slope)
            grads.append((gz.t() @ a, gz.sum(0)))
            g = gz @ linear.weight
        return grads[::-1]


class _Actor:
    """The actor's parameters in sb3-contrib's flat order (``named_parameters`` without
    "value", as ``TRPO._compute_actor_grad`` lists them) and its distribution's
    log-probability, gradient, Fisher metric and KL, on the written-out MLP."""

    def __init__(self, policy, action_space) -> None:
        self.policy = policy
        self.mlp = _Layers([*policy.mlp_extractor.policy_net, policy.action_net])
        self.discrete = isinstance(action_space, spaces.Discrete)
        if not self.discrete and not isinstance(action_space, spaces.Box):
            raise TypeError("update 'fast' handles Discrete and Box action spaces only.")
        roles = {}
        for index, (linear, _) in enumerate(self.mlp.layers):
            roles[id(linear.weight)] = (index, 0)
            roles[id(linear.bias)] = (index, 1)
        log_std = getattr(policy, "log_std", None)
        if log_std is not None:
            roles[id(log_std)] = ("log_std", 0)
        self.params = [p for name, p in policy.named_parameters() if "value" not in name]
        self.roles = [roles[id(p)] for p in self.params]
        self.sizes = [p.numel() for p in self.params]

    def split(self, flat: th.Tensor):
        """A flat vector as per-layer (dW, db) and, for a Gaussian, d log σ."""
        layers: list[list[th.Tensor | None]] = [[None, None] for _ in self.mlp.layers]
        d_log_std = None
        for (where, which), piece, p in zip(
            self.roles, th.split(flat, self.sizes), self.params, strict=True
        ):
            if where == "log_std":
                d_log_std = piece.view(p.shape)
            else:
                layers[where][which] = piece.view(p.shape)
        return [tuple(pair) for pair in layers], d_log_std

    def join(self, layer_grads, d_log_std) -> th.Tensor:
        pieces = []
        for where, which in self.roles:
            pieces.append(d_log_std if where == "log_std" else layer_grads[where][which])
        return th.cat([piece.reshape(-1) for piece in pieces])

    def features(self, obs: th.Tensor) -> th.Tensor:
        # What ActorCriticPolicy.get_distribution feeds its actor.
        return BasePolicy.extract_features(self.policy, obs, self.policy.pi_features_extractor)

    def log_prob(self, out: th.Tensor, actions: th.Tensor) -> th.Tensor:
        if self.discrete:
            return th.log_softmax(out, dim=1).gather(1, actions.view(-1, 1)).view(-1)
        log_std = self.policy.log_std
        z = (actions - out) / log_std.exp()
        return (-0.5 * z * z - log_std - 0.5 * np.log(2 * np.pi)).sum(1)

    def d_log_prob(self, out: th.Tensor, actions: th.Tensor, weight: th.Tensor):
        """Σᵢ weightᵢ ∇ log πᵢ(aᵢ): with respect to the output (N × K), and to log σ."""
        if self.discrete:
            p = th.softmax(out, dim=1)
            onehot = F.one_hot(actions, out.shape[1]).to(out.dtype)
            return weight.view(-1, 1) * (onehot - p), None
        var = (2 * self.policy.log_std).exp()
        diff = actions - out
        d_out = weight.view(-1, 1) * diff / var
        d_log_std = (weight.view(-1, 1) * (diff * diff / var - 1.0)).sum(0)
        return d_out, d_log_std

    def fisher_point(self, out: th.Tensor) -> th.Tensor:
        """What the Fisher metric at ``out`` needs, computed once per update: the
        categorical's probabilities, or the Gaussian's variances."""
        if self.discrete:
            return th.softmax(out, dim=1)
        return (2 * self.policy.log_std).exp()

    def fisher(self, point: th.Tensor, u: th.Tensor) -> th.Tensor:
        """Mᵢ uᵢ for every sample: the Fisher metric of the distribution on its output, at
        ``fisher_point``'s ``point``."""
        if self.discrete:
            pu = point * u
            return pu.sub_(point * pu.sum(1, keepdim=True))
        return u / point

    def kl(self, out: th.Tensor, old_out: th.Tensor, old_log_std) -> th.Tensor:
        """Mean over samples of KL(new ‖ old), as sb3-contrib's ``kl_divergence``."""
        if self.discrete:
            log_p, log_q = th.log_softmax(out, dim=1), th.log_softmax(old_out, dim=1)
            return (log_p.exp() * (log_p - log_q)).sum(1).mean()
        log_std = self.policy.log_std
        var, old_var = (2 * log_std).exp(), (2 * old_log_std).exp()
        per_dim = old_log_std - log_std + (var + (out - old_out) ** 2) / (2 * old_var) - 0.5
        return per_dim.sum(1).mean()


class FastTRPO(TRPO):
    """sb3-contrib's ``TRPO`` with ``train`` computed as the module docstring says; the
    rollouts, the saved model and everything else are sb3-contrib's."""

    def train(self) -> None:
        if self.sub_sampling_factor != 1:
            raise ValueError("update 'fast' takes sub_sampling_factor 1 only.")
        policy = self.policy
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        actor = _Actor(policy, self.action_space)

        # One batch of everything, drawn as sb3-contrib draws it (one numpy permutation).
        rollout = next(self.rollout_buffer.get(batch_size=None))
        obs = rollout.observations
        if actor.discrete:
            actions = rollout.actions.long().flatten()
        else:
            actions = rollout.actions
        n = len(obs)
        advantages = rollout.advantages
        if self.normalize_advantage:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

        with th.no_grad():
            features = actor.features(obs)
            cache: list = []
            old_out = actor.mlp.forward(features, cache)
            old_log_std = policy.log_std.detach().clone() if not actor.discrete else None
            ratio = th.exp(actor.log_prob(old_out, actions) - rollout.old_log_prob)
            policy_objective = (advantages * ratio).mean()

            d_out, d_log_std = actor.d_log_prob(old_out, actions, advantages * ratio / n)
            gradient = actor.join(actor.mlp.vjp(cache, d_out), d_log_std)

            damping = self.cg_damping

            point = actor.fisher_point(old_out)

            def fisher_vector_product(vector: th.Tensor) -> th.Tensor:
                layer_step, log_std_step = actor.split(vector)
                metric = actor.fisher(point, actor.mlp.jvp(cache, layer_step)).div_(n)
                d_std = 2.0 * log_std_step if log_std_step is not None else None
                return actor.join(actor.mlp.vjp(cache, metric), d_std) + damping * vector

            search_direction = conjugate_gradient_solver(
                fisher_vector_product, gradient, max_iter=self.cg_max_steps
            )
            curvature = float(th.matmul(search_direction, fisher_vector_product(search_direction)))
            max_step = float(np.sqrt(2 * self.target_kl / curvature))

            accepted, objective, kl = self._line_search(
                actor, features, actions, advantages, rollout.old_log_prob, old_out,
                old_log_std, th.split(search_direction, actor.sizes), max_step, policy_objective,
            )  # fmt: skip

        with th.no_grad():
            value_losses = self._fit_critic()

        self._n_updates += 1
        explained_var = explained_variance(
            self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()
        )
        record = self.logger.record
        record("train/policy_objective", objective.item())
        record("train/value_loss", np.mean(value_losses))
        record("train/kl_divergence_loss", kl.item() if accepted else 0.0)
        record("train/explained_variance", explained_var)
        record("train/is_line_search_success", float(accepted))
        if hasattr(policy, "log_std"):
            record("train/std", th.exp(policy.log_std).mean().item())
        record("train/n_updates", self._n_updates, exclude="tensorboard")

    def _line_search(
        self, actor: _Actor, features, actions, advantages, old_log_prob, old_out, old_log_std,
        steps, max_step: float, policy_objective,
    ):  # fmt: skip
        """sb3-contrib's backtracking line search along the natural gradient ``steps`` (per
        parameter): the first step, shrunk by ``line_search_shrinking_factor`` each try,
        that keeps the KL under ``target_kl`` and improves the objective; else the old
        parameters back. (accepted, the objective after it, its KL or None)."""
        original = [p.detach().clone() for p in actor.params]
        coefficient = 1.0
        for _ in range(self.line_search_max_iter):
            for p, start, step in zip(actor.params, original, steps, strict=True):
                p.data = start + coefficient * max_step * step.view(p.shape)
            out = actor.mlp.forward(features)
            ratio = th.exp(actor.log_prob(out, actions) - old_log_prob)
            new_objective = (advantages * ratio).mean()
            kl = actor.kl(out, old_out, old_log_std)
            if kl < self.target_kl and new_objective > policy_objective:
                return True, new_objective, kl
            coefficient *= self.line_search_shrinking_factor
        for p, start in zip(actor.params, original, strict=True):
            p.data = start.clone()
        return False, policy_objective, None

    def _fit_critic(self) -> list[float]:
        """sb3-contrib's critic loop: ``n_critic_updates`` epochs of minibatches drawn by
        the same numpy permutations, each one Adam step (the policy optimizer's state and
        hyperparameters) on the squared error of the value net alone.

        The loop is one compiled call (``critic.fit_value_net``) on flat copies of
        the value net's parameters and Adam moments, written back in torch's layout: SB3's
        sampling, autograd and Adam's per-tensor loop cost about 1.5 ms a step in Python,
        this about 0.15 ms (design §4.6)."""
        from perp_cli.fast_trpo.critic import fit_value_net

        policy, buffer = self.policy, self.rollout_buffer
        critic = _Layers([*policy.mlp_extractor.value_net, policy.value_net])
        params = [t for linear, _ in critic.layers for t in (linear.weight, linear.bias)]
        named = [p for name, p in policy.named_parameters() if "value" in name]
        activations = {activation for _, activation in critic.layers[:-1]}
        optimizer = policy.optimizer
        group = optimizer.param_groups[0]
        if (
            {id(p) for p in params} != {id(p) for p in named}
            or len(activations) > 1
            or critic.layers[-1][1] is not None
            or critic.layers[-1][0].out_features != 1
            or group["weight_decay"] != 0
            or group["amsgrad"]
            or group["maximize"]
        ):
            raise ValueError(
                "update 'fast' fits the default critic (one activation, a linear output) "
                "with plain Adam only: use update 'sb3-contrib'."
            )
        states = [optimizer.state[p] for p in params]
        steps = {float(state["step"]) for state in states if state}
        if len(steps) > 1 or (steps and not all(states)):
            raise ValueError("update 'fast': the critic's Adam steps differ between tensors.")

        def flat(key: str | None) -> np.ndarray:
            tensors = [
                p if key is None else state.get(key, th.zeros_like(p))
                for p, state in zip(params, states, strict=True)
            ]
            return np.concatenate([t.detach().numpy().reshape(-1) for t in tensors])

        weights, exp_avg, exp_avg_sq = flat(None), flat("exp_avg"), flat("exp_avg_sq")
        total = buffer.buffer_size * buffer.n_envs
        # The buffer is flattened by get(); one permutation per epoch, as get() draws them.
        orders = np.stack([np.random.permutation(total) for _ in range(self.n_critic_updates)])
        dims = np.array(
            [critic.layers[0][0].in_features] + [lin.out_features for lin, _ in critic.layers]
        )
        (beta1, beta2) = group["betas"]
        step, losses = fit_value_net(
            np.ascontiguousarray(buffer.observations.reshape(total, -1), dtype=np.float32),
            np.ascontiguousarray(buffer.returns.reshape(total), dtype=np.float32),
            orders, self.batch_size, weights, exp_avg, exp_avg_sq,
            steps.pop() if steps else 0.0, group["lr"], beta1, beta2, group["eps"], dims,
            activations != {"relu"},
        )  # fmt: skip

        offsets = np.cumsum([0, *(p.numel() for p in params)])
        for p, state, a, b in zip(params, states, offsets[:-1], offsets[1:], strict=True):
            p.data = th.from_numpy(weights[a:b].reshape(p.shape).copy())
            state["step"] = th.tensor(step, dtype=th.float32)
            state["exp_avg"] = th.from_numpy(exp_avg[a:b].reshape(p.shape).copy())
            state["exp_avg_sq"] = th.from_numpy(exp_avg_sq[a:b].reshape(p.shape).copy())
        return losses.tolist()
