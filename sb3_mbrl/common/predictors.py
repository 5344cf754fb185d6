"""Dynamics models behind one interface: the learned plan-conditional predictor f_R (the ACP is f_1) and, in
``sb3_mbrl.common.simulator``, the MuJoCo simulator (a predictor that does not learn).

Every predictor rolls plans out, ``rollout(states, plans) -> Rollout``, with a particle axis for models that draw
several samples per plan. A learned predictor also owns its normalisers, the batches it trains on (drawn from the
trajectory dataset D), its loss on such a batch and its validation errors; the algorithm only runs the optimiser.
"""

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.checks import check_int
from sb3_mbrl.common.planning import PlanningNetwork

# a batch of training data as the predictor's sample_batch returns it, the input of its loss
Batch = tuple[th.Tensor, ...]


def scale_action(action: th.Tensor, low: th.Tensor, high: th.Tensor) -> th.Tensor:
    """Planner space [-1, 1] -> action space [low, high]."""
    return low + 0.5 * (action + 1.0) * (high - low)


class Rollout(NamedTuple):
    """
    What F_H(s_t, a_t..a_{t+H-1}) predicts for a batch of plans, for the objective.

    :param final_states: s~_{t+H}, ``(batch, n_particles, state_dim)``
    :param returns: predicted sum of rewards over the plan (discounted where the rollout was given a discount),
        counted until a (predicted) termination, ``(batch, n_particles)``; None when the predictor does not predict
        rewards
    :param alive: predicted probability that the plan has not terminated by its end, ``(batch, n_particles)``;
        None where no termination is predicted (the model has seen none, or the env never terminates)
    """

    final_states: th.Tensor
    returns: th.Tensor | None
    alive: th.Tensor | None = None


def add_chunk(
    total_reward: th.Tensor | None,
    alive: th.Tensor | None,
    reward_sums: th.Tensor | None,
    termination: th.Tensor | None,
    weight: float = 1.0,
) -> tuple[th.Tensor | None, th.Tensor | None]:
    """
    One chunk of F_H into a rollout's running return and survival: the chunk's reward sum counts times the
    probability of being alive at its start and times ``weight`` (``chunk_discount``); its termination probability
    lowers the survival of what follows.

    :return: the return and the probability of being alive after the chunk (None where nothing was predicted)
    """
    if reward_sums is not None:
        if alive is not None:
            reward_sums = alive * reward_sums
        if weight != 1.0:
            reward_sums = reward_sums * weight
        total_reward = reward_sums if total_reward is None else total_reward + reward_sums
    if termination is not None:
        alive = 1.0 - termination if alive is None else alive * (1.0 - termination)
    return total_reward, alive


def chunk_discount(discount: float, start: int, n_steps: int) -> float:
    """
    The weight of the reward sum of a chunk of ``n_steps`` steps starting ``start`` steps into a plan:
    gamma^start * (1 + gamma + ... + gamma^(n-1)) / n, the mean of its steps' discounts. A plan-conditional
    predictor gives one reward sum per chunk of R steps; this weight discounts it exactly when the reward is the same
    at every step of the chunk (and always when gamma = 1 or R = 1).
    """
    if discount == 1.0:
        return 1.0
    return discount**start * (1.0 - discount**n_steps) / (n_steps * (1.0 - discount))


class Predictor(nn.Module, ABC):
    """
    What every model provides to the planner: ``rollout`` from ``planning_states`` (the part of an observation the
    model rolls out from). Learned ones (``learns``) also provide what the fit of Algorithm 1 needs.
    """

    # whether there is anything to fit
    learns: ClassVar[bool] = True
    # the fit clips the gradient's norm to this (None: no clipping)
    max_grad_norm: float | None = None
    # index of the x coordinate in the states the model rolls out, where the model knows it (None: the user's x_index)
    own_x_index: ClassVar[int | None] = None
    # dtype of the observations the model plans from
    observation_dtype: ClassVar[th.dtype] = th.float32

    @classmethod
    def prepare_env(cls, env: Any) -> Any:
        """The env as this model needs it (the simulator: its physics state in the observation)."""
        return env

    @classmethod
    def kwargs_from_env(cls, env: Any) -> dict[str, Any]:
        """Constructor arguments read off the training env, saved with the model (the simulator: how to rebuild it)."""
        return {}

    def planning_states(self, observations: th.Tensor) -> th.Tensor:
        """``(n_envs, obs_dim)`` -> the states rollouts start from, ``(n_envs, state_dim)``."""
        return observations

    @abstractmethod
    def rollout(
        self, states: th.Tensor, plans: th.Tensor, generator: th.Generator | None = None, discount: float = 1.0
    ) -> Rollout:
        """
        :param states: ``(batch, state_dim)``
        :param plans: actions in [-1, 1], ``(batch, horizon, act_dim)``
        :param generator: the draws of a stochastic model (its particles) come from it (None: torch's global one)
        :param discount: gamma: the reward k steps into the plan counts gamma^k (1: the plain sum)
        """

    def planning_rollout(
        self, states: th.Tensor, plans: th.Tensor, generator: th.Generator | None = None, discount: float = 1.0
    ) -> Rollout:
        """``rollout`` as the planner calls it: with the planning copy of a learned model's network, if it has one."""
        if discount == 1.0:  # a predictor written before discounts (rollout(states, plans, generator)) plugs in still
            return self.rollout(states, plans, generator)
        return self.rollout(states, plans, generator, discount)

    def configure_planning(self, dtype: th.dtype = th.float32, compile: bool = False) -> None:
        """
        How ``planning_rollout`` runs the network: in ``dtype`` (a copy of the weights, remade when they change)
        and/or compiled. Models without a network (the simulator) plan as they always do.
        """

    @property
    def planning_compile_seconds(self) -> float:
        """Seconds this process spent compiling the planning network (0 when it is not compiled)."""
        return 0.0

    # the fit of a learned model (the algorithm calls these in this order)
    def n_training_samples(self, buffer: TrajectoryBuffer) -> int:
        """How many distinct training samples D holds (0: nothing to fit on yet)."""
        raise NotImplementedError(f"{type(self).__name__} does not learn")

    def fit_normalizers(self, buffer: TrajectoryBuffer, rng: np.random.Generator) -> None:
        """Set the input and target statistics from D."""
        raise NotImplementedError(f"{type(self).__name__} does not learn")

    def sample_batch(
        self, buffer: TrajectoryBuffer, batch_size: int, rng: np.random.Generator, validation: bool = False
    ) -> Batch:
        """A training (or held-out) batch from D, tensors on the model's device."""
        raise NotImplementedError(f"{type(self).__name__} does not learn")

    def loss(self, batch: Batch) -> th.Tensor:
        """Scalar training loss on a batch of ``sample_batch``."""
        raise NotImplementedError(f"{type(self).__name__} does not learn")

    def gradient_step(self, batch: Batch, optimizer: th.optim.Optimizer) -> th.Tensor:
        """One optimiser step on the loss of ``batch`` (gradients clipped to ``max_grad_norm`` where set).

        :return: the batch's loss, detached
        """
        loss = self.loss(batch)
        optimizer.zero_grad()
        loss.backward()
        if self.max_grad_norm is not None:
            nn.utils.clip_grad_norm_(self.parameters(), self.max_grad_norm)
        optimizer.step()
        return loss.detach()

    def validation_errors(self, buffer: TrajectoryBuffer) -> dict[str, float] | None:
        """Errors on held-out episodes of D (None when there are none)."""
        return None


class Normalizer(nn.Module):
    """Per-dimension affine normalisation with statistics of the dataset, kept in the state dict."""

    def __init__(self, size: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.register_buffer("mean", th.zeros(size))
        self.register_buffer("std", th.ones(size))

    def fit(self, data: th.Tensor) -> None:
        """:param data: samples, ``(n_samples, size)``"""
        data = data.to(th.float64)
        self.mean.copy_(data.mean(dim=0))
        self.std.copy_(data.std(dim=0, correction=0).clamp(min=self.eps))

    def normalize(self, x: th.Tensor) -> th.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, y: th.Tensor) -> th.Tensor:
        return y * self.std + self.mean


class PlanConditionalPredictor(Predictor):
    """
    f_R(s_t, a_t..a_{t+R-1}) = s~_{t+R}: one MLP application predicts the state ``plan_range`` steps ahead, and
    (``predict_reward``) the sum of the R rewards. With ``plan_range=1`` it is the action-conditional predictor (ACP).

    Intermediate predictions (paper 2.2.1): a plan of R' <= R actions is zero-padded to R and the network is told
    R' / R as an extra input, so that F_H works for any horizon H with ceil(H / R) applications. The training
    windows are of R and of H mod R steps (the chunks F_H uses), and, in episodes that ended by termination, the
    shorter windows that end at the terminal state.

    Termination: a second head on the last hidden layer predicts the probability that the window's episode
    terminated within it. It is trained once D holds a terminated episode (until then no plan is predicted to
    terminate, and the head costs nothing); F_H then weights each chunk's reward by the predicted probability of
    being still alive, so a falling Hopper's plan loses the rewards it would not get.

    Inputs and targets are normalised with dataset statistics (``fit_normalizers``). With ``predict_delta`` the
    network predicts s_{t+R'} - s_t, otherwise the raw state s_{t+R'} as in the paper.

    :param obs_dim: size of a state
    :param act_dim: size of an action (actions in [-1, 1])
    :param plan_range: R, actions consumed per application
    :param horizon: H, the planning horizon (sets the short window length H mod R and the validation horizon)
    :param net_arch: hidden layer sizes (default ``[256, 256, 256]``; paper: nine layers of 1000)
    :param activation_fn: activation between layers (paper: SELU)
    :param predict_delta: predict the change of state instead of the raw next state
    :param predict_reward: also predict the summed reward of the window
    :param intermediate_lengths: the R' it trains on: ``"horizon"``, those F_H asks for (R, and H mod R);
        ``"all"``, every R' in 1..R (R in half the windows, the others alike), so that F_k predicts every k steps
        ahead (the model study's error against steps into the future)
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
        intermediate_lengths: str = "horizon",
    ):
        super().__init__()
        if intermediate_lengths not in ("horizon", "all"):
            raise ValueError(f"intermediate_lengths must be 'horizon' or 'all', got {intermediate_lengths!r}")
        self.intermediate_lengths = intermediate_lengths
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.plan_range = check_int("plan_range", plan_range)
        self.horizon = plan_range if horizon is None else check_int("horizon", horizon)
        self.net_arch = [256, 256, 256] if net_arch is None else [check_int("net_arch", size) for size in net_arch]
        self.predict_delta = predict_delta
        self.predict_reward = predict_reward
        self.output_dim = obs_dim + int(predict_reward)
        self.activation_fn = activation_fn
        self._build_networks(obs_dim + plan_range * act_dim + 1, activation_fn)
        self.planning_dtype, self.compile_planning = th.float32, False
        self._planning_network: PlanningNetwork | None = None
        self._planning_key: tuple | None = None
        # whether D held a terminated episode at the last fit: a Python bool, so that planning never waits on the
        # device to read it, saved with the state dict as the module's extra state
        self.learns_termination = False
        self.obs_normalizer = Normalizer(obs_dim)
        self.target_normalizer = Normalizer(self.output_dim)

    def _build_networks(self, input_dim: int, activation_fn: type[nn.Module]) -> None:
        """The MLP ``net`` (features -> normalised prediction) and the termination head on its last hidden layer."""
        self.net = nn.Sequential(*create_mlp(input_dim, self.output_dim, self.net_arch, activation_fn))
        if activation_fn is nn.SELU:
            # LeCun normal initialisation keeps SELU networks self-normalising (Klambauer et al., 2017)
            for layer in self.net:
                if isinstance(layer, nn.Linear):
                    nn.init.normal_(layer.weight, std=1.0 / math.sqrt(layer.in_features))
                    nn.init.zeros_(layer.bias)
        # drawn from its own stream, so that adding the head changed no other initial weight or random draw
        with th.random.fork_rng(devices=[]):
            th.manual_seed(th.initial_seed() + 1)
            self.termination_head = nn.Linear(self.net_arch[-1] if self.net_arch else input_dim, 1)

    @property
    def window_lengths(self) -> list[int]:
        """
        R' values to train on, each drawn alike: those F_H asks for, R and H mod R for the last chunk when R does not
        divide H; with ``intermediate_lengths="all"`` R (R - 1 times) and every R' in 1..R-1.
        """
        if self.intermediate_lengths == "all":
            return [self.plan_range] * (self.plan_range - 1) + list(range(1, self.plan_range)) or [1]
        lengths = [self.plan_range]
        if self.horizon % self.plan_range:
            lengths.append(self.horizon % self.plan_range)
        return lengths

    def get_extra_state(self) -> th.Tensor:
        return th.tensor(self.learns_termination)

    # ------------------------------------------------------------------ the planning copy
    def configure_planning(self, dtype: th.dtype = th.float32, compile: bool = False) -> None:
        self.planning_dtype, self.compile_planning = dtype, bool(compile)

    def planning_layers(self) -> tuple[list[nn.Module], list[nn.Module | None]]:
        """The network as ``PlanningNetwork`` takes it: hidden layers, and the heads (prediction, termination)."""
        linears = [layer for layer in self.net if isinstance(layer, nn.Linear)]
        return linears[:-1], [linears[-1], self.termination_head]

    def planning_network(self) -> PlanningNetwork | None:
        """
        The planning copy of the network, made anew only when a weight has changed (a fit, a load) or moved; None on
        the float32 eager path, where the modules themselves plan.
        """
        if self.planning_dtype == th.float32 and not self.compile_planning:
            return None
        # a tensor's _version counts its in-place changes: optimizer steps and load_state_dict's copies move it
        key = (self.planning_dtype, self.compile_planning, *((p.data_ptr(), p._version) for p in self.parameters()))
        if key != self._planning_key:
            hidden, heads = self.planning_layers()
            self._planning_network = PlanningNetwork(
                hidden, heads, self.activation_fn, self.planning_dtype, self.compile_planning
            )
            self._planning_key = key
        return self._planning_network

    def planning_rollout(
        self, states: th.Tensor, plans: th.Tensor, generator: th.Generator | None = None, discount: float = 1.0
    ) -> Rollout:
        return self.rollout(states, plans, generator, discount, network=self.planning_network())

    @property
    def planning_compile_seconds(self) -> float:
        network = self._planning_network
        return 0.0 if network is None else network.compile_seconds

    def set_extra_state(self, state: th.Tensor) -> None:
        self.learns_termination = bool(state)

    # ------------------------------------------------------------------ the model
    def forward_normalized(
        self,
        states: th.Tensor,
        actions: th.Tensor,
        n_steps: th.Tensor | int | None = None,
        network: PlanningNetwork | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """
        :param states: s_t, ``(batch, obs_dim)``
        :param actions: a_t..a_{t+R'-1}, ``(batch, R', act_dim)`` with R' <= plan_range (zero-padded if shorter)
        :param n_steps: R' per row ``(batch,)`` or for all rows; default: ``actions.shape[1]``
        :param network: the planning copy to run instead of the modules (``planning_network``)
        :return: normalised prediction ``(batch, output_dim)`` and the termination logit ``(batch,)`` (None while
            no termination has been seen), float32
        """
        features = self._features(states, actions, n_steps)
        if network is not None:
            outputs = network(features, heads=(0, 1) if self.learns_termination else (0,))
            return outputs[0], outputs[1][:, 0] if self.learns_termination else None
        if not self.learns_termination:
            return self.net(features), None
        hidden = self.net[:-1](features)
        return self.net[-1](hidden), self.termination_head(hidden)[:, 0]

    def _features(self, states: th.Tensor, actions: th.Tensor, n_steps: th.Tensor | int | None) -> th.Tensor:
        """
        The network's input [normalised s_t, a_t..a_{t+R-1} zero-padded to R, R' / R] for any leading batch dims.

        :param states: ``(*batch, obs_dim)``
        :param actions: ``(*batch, R', act_dim)``, R' <= plan_range
        :param n_steps: R' per row ``(*batch,)`` or for all rows; default: R'
        :return: ``(*batch, obs_dim + plan_range * act_dim + 1)``
        """
        batch, length = actions.shape[:-2], actions.shape[-2]
        if length > self.plan_range:
            raise ValueError(f"a plan chunk has at most plan_range={self.plan_range} actions, got {length}")
        if length < self.plan_range:
            padding = actions.new_zeros(*batch, self.plan_range - length, self.act_dim)
            actions = th.cat([actions, padding], dim=-2)
        if n_steps is None:
            n_steps = length
        if isinstance(n_steps, int):
            fraction = states.new_full((*batch, 1), n_steps / self.plan_range)
        else:
            fraction = (n_steps.to(states.dtype) / self.plan_range)[..., None]
        return th.cat([self.obs_normalizer.normalize(states), actions.reshape(*batch, -1), fraction], dim=-1)

    def forward(
        self,
        states: th.Tensor,
        actions: th.Tensor,
        n_steps: th.Tensor | int | None = None,
        network: PlanningNetwork | None = None,
    ) -> tuple[th.Tensor, th.Tensor | None, th.Tensor | None]:
        """
        # f_R(s_t, a_t..a_{t+R'-1}) = s~_{t+R'}

        :param network: the planning copy to run instead of the modules (the state update stays float32)
        :return: predicted s_{t+R'} ``(batch, obs_dim)``, summed reward ``(batch,)`` (None without reward head) and
            probability that the episode terminates within these R' steps ``(batch,)`` (None while none was seen)
        """
        output, termination_logit = self.forward_normalized(states, actions, n_steps, network)
        output = self.target_normalizer.denormalize(output)
        next_states = output[:, : self.obs_dim]
        if self.predict_delta:
            next_states = states + next_states
        reward_sums = output[:, self.obs_dim] if self.predict_reward else None
        termination = None if termination_logit is None else th.sigmoid(termination_logit)
        return next_states, reward_sums, termination

    def rollout(
        self,
        states: th.Tensor,
        plans: th.Tensor,
        generator: th.Generator | None = None,
        discount: float = 1.0,
        network: PlanningNetwork | None = None,
    ) -> Rollout:
        """
        # F_H(s_t, a_t..a_{t+H-1}): f_R applied ceil(H / R) times, the last chunk with R' = H mod R actions;
        # the return sums each chunk's reward times the predicted probability of being alive at its start
        # (and times ``chunk_discount`` with a discount).

        :param states: ``(batch, obs_dim)``
        :param plans: ``(batch, horizon, act_dim)``
        :param discount: gamma of the return (1: the plain sum)
        :param network: the planning copy to run instead of the modules
        :return: s~_{t+H} ``(batch, 1, obs_dim)``, the predicted return ``(batch, 1)`` (or None) and the probability
            of being alive at the end ``(batch, 1)`` (or None)
        """
        total_reward = alive = None
        horizon = plans.shape[1]
        for start in range(0, horizon, self.plan_range):
            states, reward_sums, termination = self(states, plans[:, start : start + self.plan_range], network=network)
            weight = chunk_discount(discount, start, min(self.plan_range, horizon - start))
            total_reward, alive = add_chunk(total_reward, alive, reward_sums, termination, weight)
        return Rollout(
            states[:, None],
            None if total_reward is None else total_reward[:, None],
            None if alive is None else alive[:, None],
        )

    # ------------------------------------------------------------------ fitting on windows of D
    def _device(self) -> th.device:
        return self.obs_normalizer.mean.device

    def _windows(
        self,
        buffer: TrajectoryBuffer,
        batch_size: int,
        rng: np.random.Generator,
        validation: bool,
        window_length: int | None = None,
        episode_weights: np.ndarray | None = None,
    ) -> Batch:
        """
        Windows of D as tensors ``(states, actions, n_steps, next_states, reward_sums, terminations)``: f_R's
        training windows (R' from ``window_lengths``, padded to R, terminal ones included), or with ``window_length``
        whole plans of exactly that many steps; ``episode_weights`` as ``TrajectoryBuffer.sample_windows``.
        """
        if window_length is None:
            samples = buffer.sample_windows(
                batch_size, self.plan_range, self.window_lengths, rng, validation, episode_weights=episode_weights
            )
        else:
            samples = buffer.sample_windows(
                batch_size, window_length, [window_length], rng, validation, include_terminal=False
            )
        return self._to_tensors(samples)

    def _to_tensors(self, arrays) -> Batch:
        """numpy arrays of a batch as tensors on the model's device (floats as float32)."""
        device = self._device()
        return tuple(
            th.as_tensor(array, device=device, dtype=th.float32 if array.dtype.kind == "f" else None)
            for array in arrays
        )

    def n_training_samples(self, buffer: TrajectoryBuffer) -> int:
        return buffer.n_windows(min(self.window_lengths))

    def fit_normalizers(self, buffer: TrajectoryBuffer, rng: np.random.Generator) -> None:
        """Input statistics from all training states of D, target statistics from up to 20,000 sampled windows."""
        states, _, _, next_states, reward_sums, _ = self._windows(
            buffer, min(buffer.n_windows(min(self.window_lengths)), 20_000), rng, validation=False
        )
        self.learns_termination = buffer.has_terminations
        device = self._device()
        self.obs_normalizer.fit(th.as_tensor(buffer.states(), device=device, dtype=th.float32))
        self.target_normalizer.fit(self._raw_targets(states, next_states, reward_sums))

    def _raw_targets(self, states: th.Tensor, next_states: th.Tensor, reward_sums: th.Tensor) -> th.Tensor:
        target = next_states - states if self.predict_delta else next_states
        if self.predict_reward:
            target = th.cat([target, reward_sums[..., None]], dim=-1)
        return target

    def sample_batch(
        self, buffer: TrajectoryBuffer, batch_size: int, rng: np.random.Generator, validation: bool = False
    ) -> Batch:
        return self._windows(buffer, batch_size, rng, validation)

    def loss(self, batch: Batch) -> th.Tensor:
        """||f_R(s_t, a_t..a_{t+R'-1}) - s_{t+R'}||^2 in normalised units (+ the termination head's cross-entropy)."""
        states, actions, n_steps, next_states, reward_sums, terminations = batch
        prediction, termination_logit = self.forward_normalized(states, actions, n_steps)
        targets = self.target_normalizer.normalize(self._raw_targets(states, next_states, reward_sums))
        loss = nn.functional.mse_loss(prediction, targets)
        if termination_logit is not None:
            loss = loss + nn.functional.binary_cross_entropy_with_logits(termination_logit, terminations)
        return loss

    @th.no_grad()
    def validation_errors(self, buffer: TrajectoryBuffer, n_windows: int = 4096) -> dict[str, float] | None:
        """
        Errors of the model on held-out episodes (fixed samples of windows), None when there are none:
        ``val_loss``, the training loss of f_R; ``val_state_error``, the mean squared error of s~_{t+R'} in units of
        the state's std, which compares predictors whatever their target (``predict_delta`` or not); and over whole
        plans of H steps, F_H's ``val_horizon_state_error`` and (with a reward head) ``val_horizon_return_error``,
        the mean absolute error of the predicted return.
        """
        if buffer.n_windows(min(self.window_lengths), validation=True) == 0:
            return None
        windows = self._windows(buffer, n_windows, np.random.default_rng(0), validation=True)
        states, actions, n_steps, next_states, _, _ = windows
        predicted_states, _, _ = self(states, actions, n_steps)
        # the training loss on held-out data (the same windows for the PCP; sequences for the RNN)
        held_out = self.sample_batch(buffer, n_windows, np.random.default_rng(0), validation=True)
        errors = {
            "val_loss": self.loss(held_out).item(),
            "val_state_error": self._scaled_error(predicted_states, next_states),
        }
        if buffer.n_windows(self.horizon, validation=True, include_terminal=False) > 0:
            states, plans, _, final_states, returns, _ = self._windows(
                buffer, n_windows, np.random.default_rng(1), validation=True, window_length=self.horizon
            )
            rollout = self.rollout(states, plans)
            errors["val_horizon_state_error"] = self._scaled_error(rollout.final_states[:, 0], final_states)
            if rollout.returns is not None:
                errors["val_horizon_return_error"] = (rollout.returns[:, 0] - returns).abs().mean().item()
        return errors

    def _scaled_error(self, predicted: th.Tensor, true: th.Tensor) -> float:
        """Mean squared error of states in units of each dimension's std."""
        return ((predicted - true) / self.obs_normalizer.std).pow(2).mean().item()
