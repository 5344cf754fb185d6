"""
A probabilistic ensemble of plan-conditional predictors (PETS's model, Chua et al. 2018, with f_R in place of the
one-step model): E members trained together as one batched network, each on its own bootstrap resample of D, each
Gaussian over s_{t+R'} (and the reward sum), planned with by trajectory sampling (TS-inf or TS-1).
"""

import math

import numpy as np
import torch as th
from torch import nn

from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.checks import check_int
from sb3_mbrl.common.planning import PlanningNetwork
from sb3_mbrl.common.predictors import Batch, PlanConditionalPredictor, Rollout, add_chunk, chunk_discount

PROPAGATIONS = ("ts_inf", "ts_1")


class EnsembleLinear(nn.Module):
    """
    y_m = x_m W_m + b_m for every member m in one batched matmul: ``(E, batch, in) -> (E, batch, out)``.

    Initialisation per member: LeCun normal for SELU networks, otherwise a normal of std 1 / (2 sqrt(in)) truncated
    at two std (PETS's); zero biases.
    """

    def __init__(self, ensemble_size: int, in_features: int, out_features: int, selu: bool = False):
        super().__init__()
        self.weight = nn.Parameter(th.empty(ensemble_size, in_features, out_features))
        self.bias = nn.Parameter(th.zeros(ensemble_size, 1, out_features))
        if selu:
            nn.init.normal_(self.weight, std=1.0 / math.sqrt(in_features))
        else:
            std = 1.0 / (2.0 * math.sqrt(in_features))
            nn.init.trunc_normal_(self.weight, std=std, a=-2.0 * std, b=2.0 * std)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)


def soft_clamp(x: th.Tensor, low: th.Tensor, high: th.Tensor) -> th.Tensor:
    """Differentiable clamp of ``x`` to [low, high] with softplus edges (PETS's bounds on the log-variance)."""
    x = high - nn.functional.softplus(high - x)
    return low + nn.functional.softplus(x - low)


class ProbabilisticEnsemblePCP(PlanConditionalPredictor):
    """
    E plan-conditional predictors f_R^1..f_R^E, each a Gaussian N(mu_m, sigma_m^2) over the normalised target of
    ``PlanConditionalPredictor`` (s_{t+R'} or its change, and the summed reward), with a termination head each.
    With ``plan_range=1`` it is PETS's probabilistic ensemble of one-step models.

    Training: member m sees its own bootstrap resample of D, drawn per episode (each episode of D counts a Poisson(1)
    number of times for m, fixed once drawn, so that D's growth does not reshuffle older episodes), and minimises the
    Gaussian negative log-likelihood, with the log-variance held inside learned soft bounds (PETS: bounds
    initialised to [-10, 0.5] and pulled together by 0.01 (max - min) in the loss).

    Planning (``rollout``): ``n_particles`` P per plan, P a multiple of E. With ``propagation="ts_inf"`` particle p
    keeps member p mod E for the whole plan; with ``"ts_1"`` every application of f_R deals the particles to the
    members anew (a random permutation, E equal groups). Each particle's next state is drawn from its member's
    Gaussian (``sample=True``) or is its mean.

    :param obs_dim: size of a state
    :param act_dim: size of an action
    :param plan_range: R (1: PETS's one-step model)
    :param horizon: H
    :param net_arch: hidden layers of each member (default ``[256, 256, 256]``)
    :param activation_fn: activation between layers
    :param predict_delta: predict the change of state
    :param predict_reward: also predict the window's summed reward
    :param ensemble_size: E, members
    :param n_particles: P, particles per plan in ``rollout``, a multiple of E
    :param propagation: ``"ts_inf"`` or ``"ts_1"``
    :param probabilistic: Gaussian members trained by NLL; False: deterministic members trained by MSE
    :param bootstrap: each member trains on its own resample of D; False: all on D
    :param sample: draw each particle's next state from its member's Gaussian (False: take the mean)
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        plan_range: int = 50,
        horizon: int | None = None,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.SELU,
        predict_delta: bool = True,
        predict_reward: bool = True,
        ensemble_size: int = 5,
        n_particles: int = 20,
        propagation: str = "ts_inf",
        probabilistic: bool = True,
        bootstrap: bool = True,
        sample: bool = True,
    ):
        self.ensemble_size = check_int("ensemble_size", ensemble_size)
        self.probabilistic = bool(probabilistic)
        super().__init__(obs_dim, act_dim, plan_range, horizon, net_arch, activation_fn, predict_delta, predict_reward)
        self.n_particles = check_int("n_particles", n_particles)
        if n_particles % ensemble_size:
            raise ValueError(
                f"n_particles must be a multiple of ensemble_size={ensemble_size} (each member carries as many "
                f"particles), got {n_particles}"
            )
        if propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
        self.propagation = propagation
        self.bootstrap = bool(bootstrap)
        self.sample = bool(sample) and self.probabilistic
        # the seed of the bootstrap draws, saved with the model so that a reloaded model resamples D alike
        self.register_buffer("bootstrap_seed", th.randint(0, 2**62, ()))
        self._bootstrap_counts: dict[int, np.ndarray] = {}

    def _build_networks(self, input_dim: int, activation_fn: type[nn.Module]) -> None:
        selu = activation_fn is nn.SELU
        layers, size = [], input_dim
        for hidden in self.net_arch:
            layers += [EnsembleLinear(self.ensemble_size, size, hidden, selu), activation_fn()]
            size = hidden
        self.trunk = nn.Sequential(*layers)
        self.mean_head = EnsembleLinear(self.ensemble_size, size, self.output_dim, selu)
        self.log_var_head = (
            EnsembleLinear(self.ensemble_size, size, self.output_dim, selu) if self.probabilistic else None
        )
        self.termination_head = EnsembleLinear(self.ensemble_size, size, 1, selu)
        if self.probabilistic:
            self.max_log_var = nn.Parameter(th.full((self.output_dim,), 0.5))
            self.min_log_var = nn.Parameter(th.full((self.output_dim,), -10.0))

    def planning_layers(self) -> tuple[list[nn.Module], list[nn.Module | None]]:
        """Hidden layers, and the heads (mean, log-variance, termination) on the last of them."""
        hidden = [layer for layer in self.trunk if isinstance(layer, EnsembleLinear)]
        return hidden, [self.mean_head, self.log_var_head, self.termination_head]

    # ------------------------------------------------------------------ the members
    def forward_normalized(
        self,
        states: th.Tensor,
        actions: th.Tensor,
        n_steps: th.Tensor | int | None = None,
        network: PlanningNetwork | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None, th.Tensor | None]:
        """
        # f_R^m(s_t, a_t..a_{t+R'-1}) = N(mu_m, sigma_m^2) for every member m, in normalised units

        :param states: ``(ensemble_size, batch, obs_dim)``: row block m goes through member m
        :param actions: ``(ensemble_size, batch, R', act_dim)``
        :param n_steps: R' per row ``(ensemble_size, batch)`` or for all rows
        :param network: the planning copy to run instead of the modules; it computes the log-variance only when
            particles are drawn (``sample``)
        :return: mean and log-variance (None when not ``probabilistic``) ``(ensemble_size, batch, output_dim)``, and
            the termination logit ``(ensemble_size, batch)`` (None while no termination has been seen), float32
        """
        if network is not None:
            heads = [0] + [1] * self.sample + [2] * self.learns_termination
            outputs = dict(zip(heads, network(self._features(states, actions, n_steps), heads)))
            log_var = soft_clamp(outputs[1], self.min_log_var, self.max_log_var) if self.sample else None
            return outputs[0], log_var, outputs[2][..., 0] if self.learns_termination else None
        hidden = self.trunk(self._features(states, actions, n_steps))
        mean = self.mean_head(hidden)
        log_var = None
        if self.probabilistic:
            log_var = soft_clamp(self.log_var_head(hidden), self.min_log_var, self.max_log_var)
        termination_logit = self.termination_head(hidden)[..., 0] if self.learns_termination else None
        return mean, log_var, termination_logit

    def forward(
        self,
        states: th.Tensor,
        actions: th.Tensor,
        n_steps: th.Tensor | int | None = None,
        generator: th.Generator | None = None,
        network: PlanningNetwork | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None, th.Tensor | None]:
        """
        One draw (``sample``) or the mean of every member's prediction, in the state's units.

        :param states: ``(ensemble_size, batch, obs_dim)``
        :param actions: ``(ensemble_size, batch, R', act_dim)``
        :param network: the planning copy to run instead of the modules
        :return: s~_{t+R'} ``(ensemble_size, batch, obs_dim)``, the summed reward ``(ensemble_size, batch)`` (None
            without reward head) and the probability of terminating within the R' steps (None while none was seen)
        """
        mean, log_var, termination_logit = self.forward_normalized(states, actions, n_steps, network)
        if self.sample:
            noise = th.randn(mean.shape, generator=generator, device=mean.device)
            mean = mean + th.exp(0.5 * log_var) * noise
        output = self.target_normalizer.denormalize(mean)
        next_states = output[..., : self.obs_dim]
        if self.predict_delta:
            next_states = states + next_states
        reward_sums = output[..., self.obs_dim] if self.predict_reward else None
        termination = None if termination_logit is None else th.sigmoid(termination_logit)
        return next_states, reward_sums, termination

    def _member_order(self, n_rows: int, device: th.device, generator: th.Generator | None) -> th.Tensor:
        """Row order that deals rows to the members in E equal blocks: TS-inf's fixed one, or TS-1's random one."""
        if self.propagation == "ts_1":
            return th.randperm(n_rows, generator=generator, device=device)
        # row b * P + p (particle p of plan b) goes to member p mod E
        rows = th.arange(n_rows, device=device).reshape(-1, self.ensemble_size)
        return rows.T.reshape(-1)

    def rollout(
        self,
        states: th.Tensor,
        plans: th.Tensor,
        generator: th.Generator | None = None,
        discount: float = 1.0,
        network: PlanningNetwork | None = None,
    ) -> Rollout:
        """
        # F_H by trajectory sampling: P particles per plan, f_R^{m(p)} applied ceil(H / R) times to each particle

        :param states: ``(batch, obs_dim)``
        :param plans: ``(batch, horizon, act_dim)``
        :param discount: gamma of the returns (``chunk_discount`` per chunk; 1: the plain sum)
        :param network: the planning copy to run instead of the modules
        :return: s~_{t+H} ``(batch, n_particles, obs_dim)``, returns ``(batch, n_particles)`` (or None) and the
            probability of being alive at the end ``(batch, n_particles)`` (or None)
        """
        batch, horizon = plans.shape[:2]
        n_rows = batch * self.n_particles
        particles = states[:, None].expand(batch, self.n_particles, self.obs_dim).reshape(n_rows, self.obs_dim)
        plans = plans[:, None].expand(batch, self.n_particles, *plans.shape[1:]).reshape(n_rows, *plans.shape[1:])
        order = self._member_order(n_rows, plans.device, generator)
        total_reward = alive = None
        for start in range(0, horizon, self.plan_range):
            if self.propagation == "ts_1" and start > 0:
                order = self._member_order(n_rows, plans.device, generator)
            chunk = plans[order, start : start + self.plan_range]
            grouped = particles[order].reshape(self.ensemble_size, -1, self.obs_dim)
            next_states, reward_sums, termination = self(
                grouped, chunk.reshape(self.ensemble_size, -1, *chunk.shape[1:]), generator=generator, network=network
            )
            particles = _ungroup(next_states, order)
            total_reward, alive = add_chunk(
                total_reward,
                alive,
                None if reward_sums is None else _ungroup(reward_sums, order),
                None if termination is None else _ungroup(termination, order),
                chunk_discount(discount, start, min(self.plan_range, horizon - start)),
            )
        final_states = particles.reshape(batch, self.n_particles, self.obs_dim)
        returns = None if total_reward is None else total_reward.reshape(batch, self.n_particles)
        return Rollout(final_states, returns, None if alive is None else alive.reshape(batch, self.n_particles))

    # ------------------------------------------------------------------ fitting: bootstrap, NLL
    def bootstrap_weights(self, buffer: TrajectoryBuffer) -> np.ndarray:
        """
        How many times each training episode of D counts for each member, ``(ensemble_size, n_training_episodes)``:
        Poisson(1) draws, a function of (``bootstrap_seed``, episode id) only. A member whose draws are all 0 counts
        every episode once.
        """
        ids = buffer.episode_ids(validation=False)
        seed = int(self.bootstrap_seed)
        for episode_id in ids:
            if episode_id not in self._bootstrap_counts:
                rng = np.random.default_rng([seed, int(episode_id)])
                self._bootstrap_counts[int(episode_id)] = rng.poisson(1.0, self.ensemble_size)
        counts = np.stack([self._bootstrap_counts[int(i)] for i in ids], axis=1).astype(np.float64)
        counts[counts.sum(axis=1) == 0] = 1.0
        return counts

    def sample_batch(
        self, buffer: TrajectoryBuffer, batch_size: int, rng: np.random.Generator, validation: bool = False
    ) -> Batch:
        """Member m's ``batch_size`` windows from its resample of D (all of D when validating), ``(E, batch, ...)``."""
        weights = self.bootstrap_weights(buffer) if self.bootstrap and not validation else None
        members = [
            self._windows(buffer, batch_size, rng, validation, episode_weights=None if weights is None else weights[m])
            for m in range(self.ensemble_size)
        ]
        return tuple(th.stack(tensors) for tensors in zip(*members))

    def member_losses(self, batch: Batch) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """
        Per member: the Gaussian NLL (up to constants, per target dimension; the MSE when not ``probabilistic``) and
        the MSE of the mean, normalised units, ``(ensemble_size,)`` each; and the termination head's cross-entropy
        (None while no termination has been seen).
        """
        states, actions, n_steps, next_states, reward_sums, terminations = batch
        mean, log_var, termination_logit = self.forward_normalized(states, actions, n_steps)
        targets = self.target_normalizer.normalize(self._raw_targets(states, next_states, reward_sums))
        squared = (mean - targets).pow(2)
        mse = squared.mean(dim=(1, 2))
        nll = mse if log_var is None else (squared * th.exp(-log_var) + log_var).mean(dim=(1, 2))
        termination_loss = None
        if termination_logit is not None:
            termination_loss = nn.functional.binary_cross_entropy_with_logits(termination_logit, terminations)
        return nll, mse, termination_loss

    def loss(self, batch: Batch) -> th.Tensor:
        """Mean over members of the NLL (+ the log-variance bounds' pull, + the termination head's cross-entropy)."""
        nll, _, termination_loss = self.member_losses(batch)
        loss = nll.mean()
        if self.probabilistic:
            loss = loss + 0.01 * (self.max_log_var.sum() - self.min_log_var.sum())
        if termination_loss is not None:
            loss = loss + termination_loss
        return loss

    @th.no_grad()
    def validation_errors(self, buffer: TrajectoryBuffer, n_windows: int = 4096) -> dict[str, float] | None:
        """
        As ``PlanConditionalPredictor.validation_errors`` (the ensemble's mean prediction), plus per member
        ``val_nll_member_m`` and ``val_mse_member_m`` (normalised units), and over whole plans of H steps the
        particles' spread: ``val_horizon_state_std`` (std over particles of s~_{t+H}, in units of the state's std,
        mean over dimensions) and ``val_horizon_return_std``.
        """
        if buffer.n_windows(min(self.window_lengths), validation=True) == 0:
            return None
        windows = self._windows(buffer, n_windows, np.random.default_rng(0), validation=True)
        members = tuple(tensor.expand(self.ensemble_size, *tensor.shape) for tensor in windows)
        nll, mse, _ = self.member_losses(members)
        mean, _, _ = self.forward_normalized(*members[:3])
        output = self.target_normalizer.denormalize(mean.mean(dim=0))
        predicted_states = output[:, : self.obs_dim] + (windows[0] if self.predict_delta else 0.0)
        errors = {"val_loss": nll.mean().item(), "val_state_error": self._scaled_error(predicted_states, windows[3])}
        for member in range(self.ensemble_size):
            errors[f"val_nll_member_{member}"] = nll[member].item()
            errors[f"val_mse_member_{member}"] = mse[member].item()
        if buffer.n_windows(self.horizon, validation=True, include_terminal=False) > 0:
            states, plans, _, final_states, returns, _ = self._windows(
                buffer, min(n_windows, 1024), np.random.default_rng(1), validation=True, window_length=self.horizon
            )
            rollout = self.rollout(states, plans, th.Generator(device=states.device).manual_seed(0))
            errors["val_horizon_state_error"] = self._scaled_error(rollout.final_states.mean(dim=1), final_states)
            spread = rollout.final_states.std(dim=1, correction=0) / self.obs_normalizer.std
            errors["val_horizon_state_std"] = spread.mean().item()
            if rollout.returns is not None:
                errors["val_horizon_return_error"] = (rollout.returns.mean(dim=1) - returns).abs().mean().item()
                errors["val_horizon_return_std"] = rollout.returns.std(dim=1, correction=0).mean().item()
        return errors


def _ungroup(values: th.Tensor, order: th.Tensor) -> th.Tensor:
    """Member-grouped ``(ensemble_size, n_rows / ensemble_size, ...)`` values back to row order ``(n_rows, ...)``."""
    flat = values.new_empty(order.shape[0], *values.shape[2:])
    flat[order] = values.reshape(order.shape[0], *values.shape[2:])
    return flat
