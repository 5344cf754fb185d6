"""Learned dynamics models: the plan-conditional predictor f_R (the ACP is f_1)."""

import math

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn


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


class PlanConditionalPredictor(nn.Module):
    """
    f_R(s_t, a_t..a_{t+R-1}) = s~_{t+R}: one MLP application predicts the state ``plan_range`` steps ahead, and
    (``predict_reward``) the sum of the R rewards. With ``plan_range=1`` it is the action-conditional predictor (ACP).

    Intermediate predictions (paper 2.2.1): a plan of R' <= R actions is zero-padded to R and the network is told
    R' / R as an extra input, so that F_H works for any horizon H with ceil(H / R) applications.

    Inputs and targets are normalised with dataset statistics (``fit_normalizers``). With ``predict_delta`` the
    network predicts s_{t+R'} - s_t, otherwise the raw state s_{t+R'} as in the paper.

    :param obs_dim: size of a state
    :param act_dim: size of an action (actions in [-1, 1])
    :param plan_range: R, actions consumed per application
    :param net_arch: hidden layer sizes (paper: nine layers of 1000)
    :param activation_fn: activation between layers (paper: SELU)
    :param predict_delta: predict the change of state instead of the raw next state
    :param predict_reward: also predict the summed reward of the window
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        plan_range: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.SELU,
        predict_delta: bool = True,
        predict_reward: bool = True,
    ):
        super().__init__()
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.plan_range = plan_range
        self.predict_delta = predict_delta
        self.predict_reward = predict_reward
        self.output_dim = obs_dim + int(predict_reward)
        input_dim = obs_dim + plan_range * act_dim + 1
        self.net = nn.Sequential(*create_mlp(input_dim, self.output_dim, list(net_arch), activation_fn))
        if activation_fn is nn.SELU:
            # LeCun normal initialisation keeps SELU networks self-normalising (Klambauer et al., 2017)
            for layer in self.net:
                if isinstance(layer, nn.Linear):
                    nn.init.normal_(layer.weight, std=1.0 / math.sqrt(layer.in_features))
                    nn.init.zeros_(layer.bias)
        self.obs_normalizer = Normalizer(obs_dim)
        self.target_normalizer = Normalizer(self.output_dim)

    def fit_normalizers(
        self, states: th.Tensor, window_states: th.Tensor, window_next_states: th.Tensor, window_rewards: th.Tensor
    ) -> None:
        """Set input statistics from ``states`` ``(n, obs_dim)`` and target statistics from sampled windows."""
        self.obs_normalizer.fit(states)
        self.target_normalizer.fit(self._raw_targets(window_states, window_next_states, window_rewards))

    def _raw_targets(self, states: th.Tensor, next_states: th.Tensor, reward_sums: th.Tensor) -> th.Tensor:
        target = next_states - states if self.predict_delta else next_states
        if self.predict_reward:
            target = th.cat([target, reward_sums[:, None]], dim=1)
        return target

    def normalized_targets(self, states: th.Tensor, next_states: th.Tensor, reward_sums: th.Tensor) -> th.Tensor:
        """Training targets in normalised space, ``(batch, output_dim)``."""
        return self.target_normalizer.normalize(self._raw_targets(states, next_states, reward_sums))

    def forward_normalized(
        self, states: th.Tensor, actions: th.Tensor, n_steps: th.Tensor | int | None = None
    ) -> th.Tensor:
        """
        :param states: s_t, ``(batch, obs_dim)``
        :param actions: a_t..a_{t+R'-1}, ``(batch, R', act_dim)`` with R' <= plan_range (zero-padded if shorter)
        :param n_steps: R' per row ``(batch,)`` or for all rows; default: ``actions.shape[1]``
        :return: normalised prediction, ``(batch, output_dim)``
        """
        batch, length = actions.shape[:2]
        if length > self.plan_range:
            raise ValueError(f"a plan chunk has at most plan_range={self.plan_range} actions, got {length}")
        if length < self.plan_range:
            actions = th.cat([actions, actions.new_zeros(batch, self.plan_range - length, self.act_dim)], dim=1)
        if n_steps is None:
            n_steps = length
        if isinstance(n_steps, int):
            fraction = states.new_full((batch, 1), n_steps / self.plan_range)
        else:
            fraction = (n_steps.to(states.dtype) / self.plan_range)[:, None]
        features = th.cat([self.obs_normalizer.normalize(states), actions.reshape(batch, -1), fraction], dim=1)
        return self.net(features)

    def forward(
        self, states: th.Tensor, actions: th.Tensor, n_steps: th.Tensor | int | None = None
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """
        # f_R(s_t, a_t..a_{t+R'-1}) = s~_{t+R'}

        :return: predicted s_{t+R'} ``(batch, obs_dim)`` and summed reward ``(batch,)`` (None without reward head)
        """
        output = self.target_normalizer.denormalize(self.forward_normalized(states, actions, n_steps))
        next_states = output[:, : self.obs_dim]
        if self.predict_delta:
            next_states = states + next_states
        reward_sums = output[:, self.obs_dim] if self.predict_reward else None
        return next_states, reward_sums

    def rollout(self, states: th.Tensor, plans: th.Tensor) -> tuple[th.Tensor, th.Tensor | None]:
        """
        # F_H(s_t, a_t..a_{t+H-1}): f_R applied ceil(H / R) times, the last chunk with R' = H mod R actions.

        :param states: ``(batch, obs_dim)``
        :param plans: ``(batch, horizon, act_dim)``
        :return: predicted s_{t+H} ``(batch, obs_dim)`` and predicted return of the plan ``(batch,)`` (or None)
        """
        total_reward = None
        for start in range(0, plans.shape[1], self.plan_range):
            states, reward_sums = self(states, plans[:, start : start + self.plan_range])
            if reward_sums is not None:
                total_reward = reward_sums if total_reward is None else total_reward + reward_sums
        return states, total_reward
