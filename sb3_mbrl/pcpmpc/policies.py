"""The PCPMPC policy: a predictor f_R and a CEM planner that together act by model-predictive control."""

import hashlib
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_mbrl.common.planners import CEMPlanner
from sb3_mbrl.common.predictors import PlanConditionalPredictor

OBJECTIVES = ("reward", "x_progress")
PREDICTORS = {"pcp": PlanConditionalPredictor}


class PCPMPCPolicy(BasePolicy):
    """
    Model-predictive control with a learned plan-conditional predictor.

    The policy's recurrent ``state`` (as in SB3's ``predict``) is the warm start of each env: the K elites of the
    previous timestep, ``(n_envs, n_elites, horizon, act_dim)``. It is reset where ``episode_start`` is set.

    :param observation_space: 1-D Box
    :param action_space: bounded Box; the planner works in [-1, 1] and actions are mapped onto it
    :param lr_schedule: learning rate schedule of the predictor's optimizer
    :param plan_range: R
    :param horizon: H
    :param n_candidates: N
    :param n_elites: K
    :param cem_iterations: CEM scoring rounds
    :param candidate_std: step std of the candidate distribution C
    :param objective: ``"reward"`` (predicted sum of rewards) or ``"x_progress"`` (predicted s_{t+H}[x_index])
    :param x_index: index of the x coordinate in the observation, for ``objective="x_progress"``
    :param predictor: which model, see ``PREDICTORS``
    :param predict_delta: the predictor outputs s_{t+R} - s_t instead of s_{t+R}
    :param net_arch: hidden layers of the predictor
    :param activation_fn: activation of the predictor
    :param optimizer_class: optimizer of the predictor (paper: AMSGrad)
    :param optimizer_kwargs: its keyword arguments
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        plan_range: int = 50,
        horizon: int = 100,
        n_candidates: int = 50,
        n_elites: int = 5,
        cem_iterations: int = 3,
        candidate_std: float = 0.2,
        objective: str = "reward",
        x_index: int | None = None,
        predictor: str = "pcp",
        predict_delta: bool = True,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.SELU,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        if optimizer_kwargs is None:
            optimizer_kwargs = {"amsgrad": True}
        super().__init__(
            observation_space, action_space, optimizer_class=optimizer_class, optimizer_kwargs=optimizer_kwargs
        )
        self.plan_range = plan_range
        self.horizon = horizon
        self.n_candidates = n_candidates
        self.n_elites = n_elites
        self.cem_iterations = cem_iterations
        self.candidate_std = candidate_std
        self.objective = objective
        self.x_index = x_index
        self.predictor_name = predictor
        self.predict_delta = predict_delta
        self.net_arch = [256, 256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.obs_dim = int(np.prod(observation_space.shape))
        self.act_dim = int(np.prod(action_space.shape))
        self.planner = CEMPlanner(horizon, self.act_dim, n_candidates, n_elites, cem_iterations, candidate_std)
        self.predictor = PREDICTORS[predictor](
            self.obs_dim,
            self.act_dim,
            plan_range,
            self.net_arch,
            activation_fn,
            predict_delta=predict_delta,
            predict_reward=objective == "reward",
        )
        self.optimizer = self.optimizer_class(self.predictor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        self.register_buffer("action_low", th.as_tensor(action_space.low, dtype=th.float32).reshape(-1))
        self.register_buffer("action_high", th.as_tensor(action_space.high, dtype=th.float32).reshape(-1))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            plan_range=self.plan_range,
            horizon=self.horizon,
            n_candidates=self.n_candidates,
            n_elites=self.n_elites,
            cem_iterations=self.cem_iterations,
            candidate_std=self.candidate_std,
            objective=self.objective,
            x_index=self.x_index,
            predictor=self.predictor_name,
            predict_delta=self.predict_delta,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
        )
        return data

    @property
    def window_lengths(self) -> list[int]:
        """R' values the planner asks for: R, and H mod R for the last chunk when R does not divide H."""
        lengths = [self.plan_range]
        if self.horizon % self.plan_range:
            lengths.append(self.horizon % self.plan_range)
        return lengths

    def score(self, observations: th.Tensor, plans: th.Tensor) -> th.Tensor:
        """
        Objective of each plan under the model, in one predictor call per range-chunk.

        :param observations: s_t, ``(n_envs, obs_dim)``
        :param plans: ``(n_envs, n_candidates, horizon, act_dim)``
        :return: ``(n_envs, n_candidates)``
        """
        n_envs, n_plans = plans.shape[:2]
        states = observations[:, None].expand(n_envs, n_plans, self.obs_dim).reshape(n_envs * n_plans, self.obs_dim)
        final_states, returns = self.predictor.rollout(states, plans.reshape(n_envs * n_plans, *plans.shape[2:]))
        if self.objective == "x_progress":
            # r^(s_{t+H}) = s~_{t+H}[x]
            return final_states[:, self.x_index].reshape(n_envs, n_plans)
        return returns.reshape(n_envs, n_plans)

    @th.no_grad()
    def plan(
        self,
        observations: th.Tensor,
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        p_t = argmax r^(F_H(s_t, a_t..a_{t+H-1})) by CEM.

        :param observations: ``(n_envs, obs_dim)``
        :param warm_start: previous elites (not yet shifted), ``(n_envs, n_elites, horizon, act_dim)``
        :param warm_start_mask: which envs have a warm start, ``(n_envs,)``
        :return: actions in [-1, 1] ``(n_envs, act_dim)`` and the elites ``(n_envs, n_elites, horizon, act_dim)``
        """
        if warm_start is not None:
            warm_start = self.planner.shift(warm_start, generator)
        return self.planner.plan(
            lambda plans: self.score(observations, plans),
            observations.shape[0],
            device=observations.device,
            warm_start=warm_start,
            warm_start_mask=warm_start_mask,
            generator=generator,
        )

    def scale_action(self, action: th.Tensor) -> th.Tensor:
        """Planner space [-1, 1] -> action space [low, high]."""
        return self.action_low + 0.5 * (action + 1.0) * (self.action_high - self.action_low)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        actions, _ = self.plan(observation.float(), generator=self._generator(deterministic, observation))
        return self.scale_action(actions)

    def _generator(self, deterministic: bool, *inputs: th.Tensor | np.ndarray | None) -> th.Generator | None:
        """With ``deterministic``, a generator seeded from the inputs, so that the same inputs plan alike."""
        if not deterministic:
            return None
        digest = hashlib.blake2b(digest_size=8)
        for value in inputs:
            if value is not None:
                value = value.detach().cpu().numpy() if isinstance(value, th.Tensor) else value
                digest.update(np.ascontiguousarray(value).tobytes())
        generator = th.Generator(device=self.device)
        generator.manual_seed(int.from_bytes(digest.digest(), "little") & (2**63 - 1))
        return generator

    def predict(
        self,
        observation: np.ndarray,
        state: np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """
        :param observation: ``(n_envs, obs_dim)`` or one ``(obs_dim,)``
        :param state: warm-start elites from the previous call, ``(n_envs, n_elites, horizon, act_dim)``, or None
        :param episode_start: ``(n_envs,)``, where set the warm start is dropped
        :param deterministic: the same (parameters, observation, state) give the same action
        :return: actions in the action space and the new state
        """
        self.set_training_mode(False)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        obs_tensor = obs_tensor.float()
        if not th.isfinite(obs_tensor).all():
            raise ValueError("observation contains non-finite values (NaN or inf); the planner cannot act on it")
        n_envs = obs_tensor.shape[0]
        warm_start = warm_start_mask = None
        if state is not None:
            expected = (n_envs, self.n_elites, self.horizon, self.act_dim)
            if np.shape(state) != expected:
                raise ValueError(f"state must be the warm-start plans of shape {expected}, got {np.shape(state)}")
            warm_start = th.as_tensor(state, dtype=th.float32, device=self.device)
            if episode_start is not None:
                keep = ~np.asarray(episode_start, dtype=bool).reshape(-1)
                # an env whose episode starts plans from scratch: its old plans must not matter, not even to the seed
                warm_start = warm_start * th.as_tensor(keep, device=self.device)[:, None, None, None]
                warm_start_mask = th.as_tensor(keep, device=self.device)
                if not keep.any():
                    warm_start = warm_start_mask = None
        generator = self._generator(deterministic, obs_tensor, warm_start, warm_start_mask)
        actions, elites = self.plan(obs_tensor, warm_start, warm_start_mask, generator)
        actions = self.scale_action(actions).cpu().numpy().reshape((-1, *self.action_space.shape))
        if not vectorized_env:
            actions = actions.squeeze(axis=0)
        return actions, elites.cpu().numpy()


MlpPolicy = PCPMPCPolicy
