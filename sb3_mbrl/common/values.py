"""Terminal values: what a plan's final state is worth beyond the horizon, learned from the real transitions of D.

The planner's objective with a terminal value (LOOP, TD-MPC; Sikchi et al. 2021, Hansen et al. 2022):

    J(a_t..a_{t+H-1}) = sum_k gamma^k r~_{t+k} + gamma^H * alive~_{t+H} * V(s~_{t+H})

where a plan-conditional predictor gives one reward sum per chunk of R steps, discounted by the chunk's mean
discount (``sb3_mbrl.common.predictors.chunk_discount``), and ``alive~`` is the predicted probability that the plan
has not terminated (a terminated plan is worth nothing after its end). For the probabilistic ensemble the value is
taken per particle, before the particles are averaged (or penalised by ``pessimism``).

Two learners of V, selected by ``terminal_value``:

- ``"sac"`` / ``"td3"``: Stable-Baselines3's SAC or TD3, trained off-policy by their own ``train()`` on transitions
  sampled from D (``DatasetReplayBuffer``); V(s) = min_i Q_i(s, pi(s)) with the actor's deterministic action, and
  the actor guides the planner (its plan among the candidates, and optionally a penalty on executed actions far
  from its own).
- ``"td"``: V(s) of the planner's own behaviour, fitted by n-step TD on D's episodes with a Polyak-averaged target
  network (POLO, TD-MPC's value of its own data); there is no actor.
"""

import copy
import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.checks import check_float, check_int

# terminal_value="name" -> the SB3 off-policy algorithm that learns it (the TD value of the planner: "td")
ACTOR_CRITIC_LEARNERS: dict[str, type[OffPolicyAlgorithm]] = {"sac": SAC, "td3": TD3}
TERMINAL_VALUES = (*ACTOR_CRITIC_LEARNERS, "td")


class TerminalValue(nn.Module, ABC):
    """
    V(s) of the states where plans end, batched; ``ready`` says whether it has been trained (an untrained value
    counts 0 in the objective). Actor-critic values also give their actor's actions.
    """

    # whether ``actions`` exists (an actor to guide the planner)
    has_actor: ClassVar[bool] = False

    def __init__(self):
        super().__init__()
        # a Python bool saved with the parameters (get_extra_state), so that a loaded model plans as the saved one
        self.ready = False

    def get_extra_state(self) -> th.Tensor:
        return th.tensor(self.ready)

    def set_extra_state(self, state: th.Tensor) -> None:
        self.ready = bool(state)

    @abstractmethod
    def values(self, states: th.Tensor) -> th.Tensor:
        """``(batch, obs_dim)`` -> V(s) ``(batch,)``, float32."""

    def actions(self, states: th.Tensor) -> th.Tensor:
        """The actor's deterministic action in [-1, 1], ``(batch, obs_dim)`` -> ``(batch, act_dim)``."""
        raise NotImplementedError(f"{type(self).__name__} has no actor")


class ActorCriticValue(TerminalValue):
    """
    V(s) = min_i Q_i(s, pi(s)) of a Stable-Baselines3 SAC or TD3 policy (its critics, its actor's deterministic
    action): the pessimistic estimate both algorithms bootstrap from.

    :param policy_class: ``SACPolicy`` or ``TD3Policy`` (any SB3 policy with ``actor``, ``critic`` and ``_predict``)
    :param policy_kwargs: its constructor arguments (``policy._get_constructor_parameters()``)
    """

    has_actor = True

    def __init__(self, policy_class: type[BasePolicy], policy_kwargs: dict[str, Any]):
        super().__init__()
        self.policy_class, self.policy_kwargs = policy_class, policy_kwargs
        self.policy = policy_class(**policy_kwargs)

    def actions(self, states: th.Tensor) -> th.Tensor:
        return self.policy._predict(states, deterministic=True)

    def values(self, states: th.Tensor) -> th.Tensor:
        q_values = self.policy.critic(states, self.actions(states))
        return th.cat(q_values, dim=1).min(dim=1).values


class StateValue(TerminalValue):
    """
    V(s) of the planner's own behaviour: an MLP on normalised states, its output in units of ``value_scale``, with a
    Polyak-averaged copy (``target_net``) for the TD targets. The normalisation is set from D before each training.

    :param obs_dim: size of a state
    :param net_arch: hidden layers
    :param activation_fn: their activation
    """

    def __init__(self, obs_dim: int, net_arch: list[int] | None = None, activation_fn: type[nn.Module] = nn.ReLU):
        super().__init__()
        self.obs_dim = obs_dim
        self.net_arch = [256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.net = nn.Sequential(*create_mlp(obs_dim, 1, self.net_arch, activation_fn))
        self.target_net = copy.deepcopy(self.net).requires_grad_(False)
        self.register_buffer("obs_mean", th.zeros(obs_dim))
        self.register_buffer("obs_std", th.ones(obs_dim))
        self.register_buffer("value_scale", th.ones(()))

    def values(self, states: th.Tensor, target: bool = False) -> th.Tensor:
        features = (states - self.obs_mean) / self.obs_std
        return (self.target_net if target else self.net)(features)[:, 0] * self.value_scale


class DatasetReplayBuffer:
    """
    D's real transitions as Stable-Baselines3's off-policy algorithms sample them (``ReplayBuffer.sample``): single
    steps (s, a, r, s', done) drawn uniformly from D's training episodes, actions in [-1, 1] (SB3's scaled actions),
    ``done`` set only at a termination (a time limit's truncation bootstraps, as SB3's ``handle_timeout_termination``).

    :param buffer: the trajectory dataset D
    :param device: where the tensors go
    :param seed: seed of the draws
    """

    def __init__(self, buffer: TrajectoryBuffer, device: th.device | str, seed: int | None = None):
        self.buffer, self.device = buffer, th.device(device)
        self.rng = np.random.default_rng(seed)

    def sample(self, batch_size: int, env: Any = None) -> ReplayBufferSamples:
        windows = self.buffer.sample_windows(batch_size, 1, [1], self.rng)

        def tensor(array: np.ndarray) -> th.Tensor:
            return th.as_tensor(np.asarray(array, dtype=np.float32), device=self.device)

        return ReplayBufferSamples(
            observations=tensor(windows.states),
            actions=tensor(windows.actions[:, 0]),
            next_observations=tensor(windows.next_states),
            dones=tensor(windows.terminations)[:, None],
            rewards=tensor(windows.reward_sums)[:, None],
        )


class ValueLearner(ABC):
    """
    Trains a ``TerminalValue`` on D. The algorithm builds the value (``value_function_spec``) in its policy, hands it
    over (``attach``) and calls ``train`` between collection phases.

    :param gamma: the discount of the value, and of the rewards inside plans
    """

    # sequences or transitions per gradient step
    batch_size: int
    # gradient steps so far (the MPC algorithm saves it, so that a loaded learner counts on)
    n_updates: int

    def __init__(self, gamma: float):
        self.gamma = check_float("gamma", gamma, below=1.0)
        self.value_function: TerminalValue | None = None

    @abstractmethod
    def value_function_spec(self) -> tuple[type[TerminalValue], dict[str, Any]]:
        """The value's class and constructor arguments (what the policy builds and saves)."""

    @abstractmethod
    def attach(self, value_function: TerminalValue) -> None:
        """Train ``value_function`` (the policy's) from now on."""

    @abstractmethod
    def set_buffer(self, buffer: TrajectoryBuffer) -> None:
        """Train on the transitions of ``buffer`` (D) from now on."""

    @abstractmethod
    def train(self, gradient_steps: int, logger: Any) -> None:
        """``gradient_steps`` updates on D, their losses recorded under ``value/``."""

    @abstractmethod
    def torch_save_params(self) -> tuple[list[str], list[str]]:
        """State dicts and tensors to save beside the policy (optimizers...), as attribute paths from the learner."""


class ActorCriticLearner(ValueLearner):
    """
    SAC or TD3 of Stable-Baselines3 as the learner of V: the algorithm itself (``model``, built on a VecEnv that only
    has the spaces, never stepped), trained by its own ``train(gradient_steps, batch_size)`` on ``DatasetReplayBuffer``.

    :param algorithm: ``"sac"`` or ``"td3"``
    :param observation_space: the env's
    :param action_space: the env's
    :param device: torch device
    :param seed: seed of its networks' initialisation and of its draws from D
    :param kwargs: the algorithm's constructor arguments (``learning_rate``, ``gamma``, ``tau``, ``batch_size``,
        ``policy_kwargs``, ``ent_coef``, ``policy_delay``...); ``buffer_size``, ``learning_starts``, ``train_freq``
        and ``gradient_steps`` are the MPC algorithm's business and refused here
    """

    def __init__(
        self,
        algorithm: str,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        device: th.device | str,
        seed: int | None = None,
        **kwargs: Any,
    ):
        refused = sorted({"buffer_size", "learning_starts", "train_freq", "gradient_steps", "env"} & set(kwargs))
        if refused:
            raise ValueError(
                f"value_kwargs: {refused} are set by the MPC algorithm (value_learning_starts, value_updates_per_step; "
                "the dataset D is the replay buffer), not by the value learner"
            )
        env = DummyVecEnv([lambda: _SpacesEnv(observation_space, action_space)])
        self.model: OffPolicyAlgorithm = ACTOR_CRITIC_LEARNERS[algorithm](
            "MlpPolicy", env, buffer_size=1, device=device, seed=seed, **kwargs
        )
        super().__init__(self.model.gamma)
        self.seed = seed

    def value_function_spec(self) -> tuple[type[TerminalValue], dict[str, Any]]:
        policy = self.model.policy
        return ActorCriticValue, {"policy_class": type(policy), "policy_kwargs": policy._get_constructor_parameters()}

    @property
    def batch_size(self) -> int:
        return self.model.batch_size

    def attach(self, value_function: TerminalValue) -> None:
        # the policy plans with the very networks the algorithm trains
        value_function.policy = self.model.policy
        self.value_function = value_function

    def set_buffer(self, buffer: TrajectoryBuffer) -> None:
        self.model.replay_buffer = DatasetReplayBuffer(buffer, self.model.device, self.seed)

    def train(self, gradient_steps: int, logger: Any) -> None:
        self.model.set_logger(_PrefixedLogger(logger, "value/"))
        self.model.train(gradient_steps, self.model.batch_size)
        self.value_function.ready = True

    @property
    def n_updates(self) -> int:
        return self.model._n_updates

    @n_updates.setter
    def n_updates(self, value: int) -> None:
        # TD3 updates its actor and target networks when _n_updates is a multiple of policy_delay
        self.model._n_updates = value

    def torch_save_params(self) -> tuple[list[str], list[str]]:
        # the policy (actor, critics, target critics) is saved as part of the MPC policy
        state_dicts, variables = self.model._get_torch_save_params()
        return [f"model.{name}" for name in state_dicts if name != "policy"], [f"model.{name}" for name in variables]


class TDValueLearner(ValueLearner):
    """
    V(s) of the planner's own behaviour by n-step TD on D's training episodes: the target of s_t is
    sum_{k<n'} gamma^k r_{t+k} + gamma^{n'} V_target(s_{t+n'}), with n' = n or fewer where the episode ends (no
    bootstrap after a termination), the loss the squared error in units of ``value_scale`` (the rewards' scale
    over 1 / (1 - gamma)), Adam, and the target network Polyak-averaged with ``tau`` after each step.

    :param obs_dim: size of a state
    :param device: torch device
    :param gamma: discount
    :param n_steps: n of the n-step targets
    :param learning_rate: Adam's
    :param batch_size: sequences per gradient step
    :param tau: Polyak coefficient of the target network
    :param net_arch: hidden layers of V
    :param activation_fn: their activation
    :param seed: seed of the draws from D
    """

    def __init__(
        self,
        obs_dim: int,
        device: th.device | str,
        gamma: float = 0.99,
        n_steps: int = 10,
        learning_rate: float = 3e-4,
        batch_size: int = 256,
        tau: float = 0.005,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        seed: int | None = None,
    ):
        super().__init__(gamma)
        self.obs_dim, self.device = obs_dim, th.device(device)
        self.n_steps = check_int("n_steps", n_steps)
        self.learning_rate = check_float("learning_rate", learning_rate)
        self.batch_size = check_int("batch_size", batch_size)
        self.tau = check_float("tau", tau, below=1.0 + 1e-12)
        self.net_arch, self.activation_fn = net_arch, activation_fn
        self.rng = np.random.default_rng(seed)
        self.buffer: TrajectoryBuffer | None = None
        self.optimizer: th.optim.Optimizer | None = None
        self.n_updates = 0

    def value_function_spec(self) -> tuple[type[TerminalValue], dict[str, Any]]:
        return StateValue, {"obs_dim": self.obs_dim, "net_arch": self.net_arch, "activation_fn": self.activation_fn}

    def attach(self, value_function: TerminalValue) -> None:
        self.value_function = value_function
        self.optimizer = th.optim.Adam(value_function.net.parameters(), lr=self.learning_rate)

    def set_buffer(self, buffer: TrajectoryBuffer) -> None:
        self.buffer = buffer

    def _set_normalization(self) -> None:
        value, states = self.value_function, self.buffer.states()
        rewards = np.concatenate(
            [r for (_, _, r), held_out in zip(self.buffer.episodes, self.buffer.is_validation) if not held_out]
        )
        value.obs_mean.copy_(th.as_tensor(states.mean(axis=0)))
        value.obs_std.copy_(th.as_tensor(np.maximum(states.std(axis=0), 1e-6)))
        value.value_scale.fill_(max(float(np.abs(rewards).mean()), 1e-3) / (1.0 - self.gamma))

    def train(self, gradient_steps: int, logger: Any) -> None:
        value = self.value_function
        self._set_normalization()
        discounts = self.gamma ** th.arange(self.n_steps, dtype=th.float32, device=self.device)
        losses = []
        for _ in range(gradient_steps):
            batch = self.buffer.sample_sequences(self.batch_size, self.n_steps, self.rng)
            states = th.as_tensor(batch.states, device=self.device)
            rewards = th.as_tensor(batch.rewards, device=self.device)
            mask = th.as_tensor(batch.mask, dtype=th.float32, device=self.device)
            terminated = th.as_tensor(batch.terminations, device=self.device).sum(dim=1) > 0
            with th.no_grad():
                # padding repeats the episode's last state: states[:, -1] is s_{t+n'}
                bootstrap = self.gamma ** mask.sum(dim=1) * value.values(states[:, -1], target=True)
                targets = (rewards * discounts).sum(dim=1) + th.where(terminated, 0.0, bootstrap)
            loss = nn.functional.mse_loss(value.values(states[:, 0]) / value.value_scale, targets / value.value_scale)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            polyak_update(value.net.parameters(), value.target_net.parameters(), self.tau)
            losses.append(loss.item())
        self.n_updates += gradient_steps
        value.ready = True
        logger.record("value/loss", float(np.mean(losses)))
        logger.record("value/n_updates", self.n_updates, exclude="tensorboard")

    def torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["optimizer"], []


def make_value_learner(
    terminal_value: str,
    observation_space: spaces.Box,
    action_space: spaces.Box,
    device: th.device | str,
    seed: int | None,
    value_kwargs: dict[str, Any] | None,
) -> ValueLearner:
    """The learner a ``terminal_value`` setting names, with ``value_kwargs`` as its settings."""
    kwargs = dict(value_kwargs or {})
    if terminal_value in ACTOR_CRITIC_LEARNERS:
        return ActorCriticLearner(terminal_value, observation_space, action_space, device, seed, **kwargs)
    if terminal_value == "td":
        try:
            return TDValueLearner(int(np.prod(observation_space.shape)), device, seed=seed, **kwargs)
        except TypeError as error:
            raise ValueError(f"value_kwargs: {error} (terminal_value='td')") from error
    raise ValueError(f"terminal_value must be None or one of {list(TERMINAL_VALUES)}, got {terminal_value!r}")


def discounted_returns_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = sum_k gamma^k r_{t+k} for every t of one episode, ``(T,)`` -> ``(T,)``."""
    returns, running = np.empty(len(rewards), dtype=np.float64), 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns


def value_tail_steps(gamma: float, tolerance: float = 0.01) -> int:
    """Steps after which gamma^k < ``tolerance``: a truncated episode's return-to-go is exact to that fraction."""
    return math.ceil(math.log(tolerance) / math.log(gamma))


class _SpacesEnv(gym.Env):
    """An env that only has spaces: what an SB3 algorithm is built on when it never steps an env itself."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        raise RuntimeError("the value learner is trained on the MPC algorithm's dataset, never on an env of its own")

    def step(self, action):
        raise RuntimeError("the value learner is trained on the MPC algorithm's dataset, never on an env of its own")


class _PrefixedLogger:
    """An SB3 logger whose ``record`` keys ``train/x`` become ``{prefix}x`` (the value learner's own losses)."""

    def __init__(self, logger: Any, prefix: str):
        self._logger, self._prefix = logger, prefix

    def record(self, key: str, value: Any, exclude: Any = None) -> None:
        self._logger.record(self._prefix + key.split("/", 1)[-1], value, exclude)

    def record_mean(self, key: str, value: Any, exclude: Any = None) -> None:
        self._logger.record_mean(self._prefix + key.split("/", 1)[-1], value, exclude)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._logger, name)
