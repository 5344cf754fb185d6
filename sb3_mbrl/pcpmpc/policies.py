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
from sb3_mbrl.common.simulator import MujocoSimulator

OBJECTIVES = ("reward", "x_progress")
# "pcp": the learned f_R; "mujoco": the simulator itself, MJC (paper 3.2), which needs no learning
PREDICTORS = ("pcp", "mujoco")


class PCPMPCPolicy(BasePolicy):
    """
    Model-predictive control with a learned plan-conditional predictor, or with the MuJoCo simulator itself.

    The policy's recurrent ``state`` (as in SB3's ``predict``) is the warm start of each env: the K elites of the
    previous timestep, ``(n_envs, n_elites, horizon, act_dim)``. It is reset where ``episode_start`` is set.
    With ``predictor="mujoco"`` the observation must end with the simulator's physics state
    (``sb3_mbrl.common.simulator.PhysicsStateObservation``), from which every plan is rolled out exactly.

    :param observation_space: 1-D Box
    :param action_space: bounded Box; the planner works in [-1, 1] and actions are mapped onto it
    :param lr_schedule: learning rate schedule of the predictor's optimizer
    :param plan_range: R
    :param horizon: H
    :param n_candidates: N
    :param n_elites: K
    :param cem_iterations: CEM scoring rounds
    :param candidate_std: step std of the candidate distribution C
    :param objective: ``"reward"`` (predicted sum of rewards) or ``"x_progress"`` (predicted s_{t+H}[x_index]; with
        the simulator, the change of qpos[0])
    :param x_index: index of the x coordinate in the observation, for ``objective="x_progress"``
    :param predictor: which model, see ``PREDICTORS``
    :param simulator_env: for ``predictor="mujoco"``: ``{"id": env id, "kwargs": make kwargs}`` of the simulated env
    :param simulator_threads: for ``predictor="mujoco"``: rollout threads (None: all cores)
    :param planning_action_noise: std of Gaussian noise added (in [-1, 1] units, then clipped) to every action the
        model is given while planning; the executed action stays noise-free (paper 3.2, footnote 3)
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
        simulator_env: dict[str, Any] | None = None,
        simulator_threads: int | None = None,
        planning_action_noise: float = 0.0,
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
        self.simulator_env = simulator_env
        self.simulator_threads = simulator_threads
        self.planning_action_noise = planning_action_noise
        self.net_arch = [256, 256, 256] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.obs_dim = int(np.prod(observation_space.shape))
        self.act_dim = int(np.prod(action_space.shape))
        self.planner = CEMPlanner(horizon, self.act_dim, n_candidates, n_elites, cem_iterations, candidate_std)
        self.simulator: MujocoSimulator | None = None
        self.predictor: PlanConditionalPredictor | None = None
        self.optimizer: th.optim.Optimizer | None = None
        if predictor == "mujoco":
            if simulator_env is None:
                raise ValueError("predictor='mujoco' needs simulator_env, the id and kwargs of the simulated env")
            self.simulator = MujocoSimulator(simulator_env["id"], simulator_env["kwargs"], simulator_threads)
        else:
            self.predictor = PlanConditionalPredictor(
                self.obs_dim,
                self.act_dim,
                plan_range,
                self.net_arch,
                activation_fn,
                predict_delta=predict_delta,
                predict_reward=objective == "reward",
            )
            self.optimizer = self.optimizer_class(
                self.predictor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
            )
        # the simulator plans from the exact float64 physics state; the network works in float32
        self.observation_dtype = th.float32 if self.simulator is None else th.float64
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
            simulator_env=self.simulator_env,
            simulator_threads=self.simulator_threads,
            planning_action_noise=self.planning_action_noise,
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

    @property
    def learns(self) -> bool:
        """Whether there is a model to fit (False for the simulator)."""
        return self.predictor is not None

    def score(self, observations: th.Tensor, plans: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """
        Objective of each plan under the model: one predictor call per range-chunk, or one batched simulator rollout.

        :param observations: s_t, ``(n_envs, obs_dim)``
        :param plans: ``(n_envs, n_candidates, horizon, act_dim)``
        :return: ``(n_envs, n_candidates)``
        """
        n_envs, n_plans = plans.shape[:2]
        if self.planning_action_noise > 0:
            noise = th.randn(plans.shape, generator=generator, device=plans.device)
            plans = (plans + self.planning_action_noise * noise).clamp_(-1.0, 1.0)
        if self.simulator is not None:
            # MJC(s_t, a_t..a_{t+H-1}) from the physics state at the end of each observation
            physics = observations[:, -self.simulator.state_size :].cpu().numpy()
            actions = self.scale_action(plans).cpu().numpy().reshape(n_envs * n_plans, *plans.shape[2:])
            returns = self.simulator.returns(np.repeat(physics, n_plans, axis=0), actions, self.objective)
            return th.as_tensor(returns, device=plans.device).reshape(n_envs, n_plans)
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
            lambda plans: self.score(observations, plans, generator),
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
        observation = observation.to(self.observation_dtype)
        actions, _ = self.plan(observation, generator=self._generator(deterministic, observation))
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
        obs_tensor = obs_tensor.to(self.observation_dtype)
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
