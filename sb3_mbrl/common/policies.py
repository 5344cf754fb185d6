"""The MPC policy: a predictor, a planner and an objective that together act by model-predictive control."""

import hashlib
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_mbrl.common.checks import check_bool, check_float, check_int, lookup_class
from sb3_mbrl.common.ensemble import ProbabilisticEnsemblePCP
from sb3_mbrl.common.objectives import OBJECTIVES, Objective
from sb3_mbrl.common.planners import Planner, resolve_planner
from sb3_mbrl.common.planning import PLANNING_DTYPES
from sb3_mbrl.common.predictors import PlanConditionalPredictor, Predictor, scale_action
from sb3_mbrl.common.recurrent import RecurrentPredictor
from sb3_mbrl.common.simulator import MujocoPredictor
from sb3_mbrl.common.values import TerminalValue

# predictor="name" -> class, as SB3's policy_aliases. "pcp": the learned f_R (R=1: the ACP); "pe_pcp": a probabilistic
# ensemble of them (R=1: PETS's model); "rnn": the ACP's network trained by BPTT (paper 3.3); "mujoco": the simulator
# itself, MJC (paper 3.2), which needs no learning
PREDICTORS: dict[str, type[Predictor]] = {
    "pcp": PlanConditionalPredictor,
    "pe_pcp": ProbabilisticEnsemblePCP,
    "rnn": RecurrentPredictor,
    "mujoco": MujocoPredictor,
}


def resolve_predictor(name: str | type[Predictor]) -> type[Predictor]:
    """The predictor class of a ``predictor`` setting (a name of ``PREDICTORS`` or a ``Predictor`` subclass)."""
    return lookup_class("predictor", name, PREDICTORS, Predictor)


def resolve_objective(name: str) -> type[Objective]:
    """The objective class of an ``objective`` setting (a name of ``OBJECTIVES``)."""
    return lookup_class("objective", name, OBJECTIVES, Objective)


class MPCPolicy(BasePolicy):
    """
    p_t = argmax_{a_t..a_{t+H-1}} objective(F_H(s_t, a_t..a_{t+H-1})), then a_t = head(p_t) (model-predictive control).

    The policy's recurrent ``state`` (as in SB3's ``predict``) is the planner's warm start of each env (for CEM the K
    elites of the previous timestep, ``(n_envs, n_elites, horizon, act_dim)``). It is reset where ``episode_start``
    is set.

    :param observation_space: 1-D Box
    :param action_space: bounded Box; the planner works in [-1, 1] and actions are mapped onto it
    :param lr_schedule: learning rate schedule of the predictor's optimizer
    :param predictor_class: the model, a name of ``PREDICTORS`` or a ``Predictor`` subclass
    :param predictor_kwargs: its constructor arguments (after ``obs_dim, act_dim``)
    :param planner_class: the optimiser over plans, a name of ``PLANNERS`` or a ``Planner`` subclass
    :param planner_kwargs: its constructor arguments (after ``act_dim``; ``horizon`` among them)
    :param objective: a name of ``OBJECTIVES``: ``"reward"`` or ``"x_progress"``
    :param x_index: index of the x coordinate in the observation, for ``objective="x_progress"`` with a predictor
        that does not know it (the simulator does)
    :param planning_action_noise: std of Gaussian noise added (in [-1, 1] units, then clipped) to every action the
        model is given while planning; the executed action stays noise-free (paper 3.2, footnote 3)
    :param pessimism: kappa: a plan scores the mean of its particles' values minus kappa times their std (a
        predictor with several particles per plan: the probabilistic ensemble); 0: the mean
    :param net_arch: hidden layers of a learned predictor (its default if None)
    :param activation_fn: activation of a learned predictor (paper: SELU)
    :param optimizer_class: optimizer of a learned predictor (default Adam, with ``amsgrad=True`` unless
        ``optimizer_kwargs`` are given: the paper's AMSGrad)
    :param optimizer_kwargs: its keyword arguments (besides the learning rate); a class other than Adam gets only these
    :param planning_dtype: ``"float32"`` or ``"bfloat16"``: the dtype of the learned network's planning copy (its
        matrix products and activations; normalisation, state updates and returns stay float32)
    :param compile_planning: run the planning copy through ``torch.compile``
    :param value_function_class: a ``TerminalValue`` of the plans' final states (None: plans are worth their H
        steps of reward and nothing after)
    :param value_function_kwargs: its constructor arguments
    :param discount: gamma of the objective with a terminal value: reward k steps into the plan counts gamma^k, the
        final state's value gamma^H (1 without a value)
    :param n_actor_plans: plans of the value's actor (``TerminalValue.has_actor``) scored with the first round's
        candidates: the actor's action at each chunk start held for the chunk (R steps of a plan-conditional
        predictor), rolled out through the model; the 2nd and later with N(0, 0.1) noise on every action
    :param actor_regularization: lambda: each plan's score loses lambda x the mean squared distance of its first
        action (the one executed) from the actor's action at s_t, in [-1, 1] units (0: none)
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        predictor_class: str | type[Predictor] = "pcp",
        predictor_kwargs: dict[str, Any] | None = None,
        planner_class: str | type[Planner] = "cem",
        planner_kwargs: dict[str, Any] | None = None,
        objective: str = "reward",
        x_index: int | None = None,
        planning_action_noise: float = 0.0,
        pessimism: float = 0.0,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.SELU,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        planning_dtype: str = "float32",
        compile_planning: bool = False,
        value_function_class: type[TerminalValue] | None = None,
        value_function_kwargs: dict[str, Any] | None = None,
        discount: float = 1.0,
        n_actor_plans: int = 0,
        actor_regularization: float = 0.0,
    ):
        if planning_dtype not in PLANNING_DTYPES:
            raise ValueError(f"planning_dtype must be one of {list(PLANNING_DTYPES)}, got {planning_dtype!r}")
        check_bool("compile_planning", compile_planning)
        if optimizer_kwargs is None:
            # the paper's AMSGrad when Adam is the choice; any other optimizer gets only what the user gives it
            optimizer_kwargs = {"amsgrad": True} if optimizer_class is th.optim.Adam else {}
        super().__init__(
            observation_space, action_space, optimizer_class=optimizer_class, optimizer_kwargs=optimizer_kwargs
        )
        self.predictor_class = resolve_predictor(predictor_class)
        self.planner_class = resolve_planner(planner_class)
        self.predictor_kwargs = dict(predictor_kwargs or {})
        self.planner_kwargs = dict(planner_kwargs or {})
        self.objective_name = objective
        self.x_index = x_index
        self.planning_action_noise = planning_action_noise
        self.pessimism = pessimism
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.obs_dim = int(np.prod(observation_space.shape))
        self.act_dim = int(np.prod(action_space.shape))

        objective_type = resolve_objective(objective)
        model_kwargs = dict(self.predictor_kwargs)
        if self.predictor_class.learns:
            model_kwargs.update(
                net_arch=net_arch, activation_fn=activation_fn, predict_reward=objective_type.needs_reward
            )
        self.predictor = self.predictor_class(self.obs_dim, self.act_dim, **model_kwargs)
        self.planner = self.planner_class(act_dim=self.act_dim, **self.planner_kwargs)
        if objective_type.needs_x_index:
            own_x = self.predictor.own_x_index
            self.objective = objective_type(own_x if own_x is not None else x_index, pessimism=pessimism)
        else:
            self.objective = objective_type(pessimism=pessimism)
        self.optimizer: th.optim.Optimizer | None = None
        if self.predictor.learns:
            self.optimizer = self.optimizer_class(
                self.predictor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
            )
        self.observation_dtype = self.predictor.observation_dtype
        self.planning_dtype, self.compile_planning = planning_dtype, compile_planning
        self.predictor.configure_planning(PLANNING_DTYPES[planning_dtype], compile_planning)
        # copies: loading parameters into these buffers must never write into the env's action space
        self.register_buffer("action_low", th.tensor(action_space.low, dtype=th.float32).reshape(-1))
        self.register_buffer("action_high", th.tensor(action_space.high, dtype=th.float32).reshape(-1))
        self.value_function_class = value_function_class
        self.value_function_kwargs = dict(value_function_kwargs or {})
        self.discount = check_float("discount", discount, below=1.0 + 1e-12)
        self.n_actor_plans = check_int("n_actor_plans", n_actor_plans, minimum=0)
        self.actor_regularization = check_float("actor_regularization", actor_regularization)
        self.value_function: TerminalValue | None = None
        if value_function_class is not None:
            if not self.predictor.learns:
                raise ValueError(
                    f"a terminal value (terminal_value) needs a learned predictor, whose states are observations; "
                    f"predictor={self.predictor_class.__name__} plans in states of its own (the simulator: physics)"
                )
            self.value_function = value_function_class(**self.value_function_kwargs)
        has_actor = self.value_function is not None and self.value_function.has_actor
        if (n_actor_plans or actor_regularization) and not has_actor:
            raise ValueError(
                f"n_actor_plans={n_actor_plans} and actor_regularization={actor_regularization} need a terminal value "
                "with an actor (terminal_value='sac' or 'td3'); set them to 0"
            )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        # 1-D Box observations only: there are no images to normalise
        data.pop("normalize_images", None)
        data.update(
            # a policy loaded alone (``MPCPolicy.load``) gets SB3's dummy schedule, as SB3's own policies do
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            planning_dtype=self.planning_dtype,
            compile_planning=self.compile_planning,
            predictor_class=self.predictor_class,
            predictor_kwargs=self.predictor_kwargs,
            planner_class=self.planner_class,
            planner_kwargs=self.planner_kwargs,
            objective=self.objective_name,
            x_index=self.x_index,
            planning_action_noise=self.planning_action_noise,
            pessimism=self.pessimism,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            value_function_class=self.value_function_class,
            value_function_kwargs=self.value_function_kwargs,
            discount=self.discount,
            n_actor_plans=self.n_actor_plans,
            actor_regularization=self.actor_regularization,
        )
        return data

    @property
    def learns(self) -> bool:
        """Whether there is a model to fit (False for the simulator)."""
        return self.predictor.learns

    @property
    def uses_value(self) -> bool:
        """Whether plans are scored with the terminal value (there is one, and it has been trained)."""
        return self.value_function is not None and self.value_function.ready

    def score(
        self,
        observations: th.Tensor,
        plans: th.Tensor,
        generator: th.Generator | None = None,
        actor_actions: th.Tensor | None = None,
    ) -> th.Tensor:
        """
        Objective of each plan under the model: all plans of all envs in one rollout (with a terminal value:
        # sum_k gamma^k r~_{t+k} + gamma^H alive~ V(s~_{t+H}), per particle).

        :param observations: s_t, ``(n_envs, obs_dim)``
        :param plans: ``(n_envs, n_candidates, horizon, act_dim)``
        :param actor_actions: the actor's action at s_t ``(n_envs, act_dim)``, for ``actor_regularization``
        :return: ``(n_envs, n_candidates)``
        """
        n_envs, n_plans, horizon = plans.shape[:3]
        first_actions = plans[:, :, 0]
        if self.planning_action_noise > 0:
            noise = th.randn(plans.shape, generator=generator, device=plans.device)
            plans = (plans + self.planning_action_noise * noise).clamp_(-1.0, 1.0)
        states = self.predictor.planning_states(observations)
        states = states[:, None].expand(n_envs, n_plans, states.shape[-1]).reshape(n_envs * n_plans, -1)
        flat_plans = plans.reshape(n_envs * n_plans, *plans.shape[2:])
        discount = self.discount if self.value_function is not None else 1.0
        rollout = self.predictor.planning_rollout(states, flat_plans, generator, discount)
        terminal_values = None
        if self.uses_value:
            final = rollout.final_states
            terminal_values = self.value_function.values(final.reshape(-1, final.shape[-1])).reshape(final.shape[:2])
            if rollout.alive is not None:
                terminal_values = terminal_values * rollout.alive
            terminal_values = discount**horizon * terminal_values
        scores = self.objective(states, rollout, terminal_values).reshape(n_envs, n_plans)
        if actor_actions is not None and self.actor_regularization:
            distance = (first_actions - actor_actions[:, None]).square().mean(dim=-1)
            scores = scores - self.actor_regularization * distance
        return scores

    def actor_plans(self, observations: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """
        ``n_actor_plans`` plans of the value's actor: at each chunk start (every R steps of a plan-conditional
        predictor, every step of a one-step model) the actor's action at the predicted state, held for the chunk;
        the chunk rolled out through the model (the particles' mean state). The 2nd and later plans add N(0, 0.1)
        noise to every action.

        :param observations: ``(n_envs, obs_dim)``
        :return: ``(n_envs, n_actor_plans, horizon, act_dim)`` in [-1, 1]
        """
        horizon, chunk = self.planner.horizon, getattr(self.predictor, "plan_range", 1)
        states = self.predictor.planning_states(observations)
        chunks = []
        for start in range(0, horizon, chunk):
            length = min(chunk, horizon - start)
            actions = self.value_function.actions(states)
            chunks.append(actions[:, None].expand(-1, length, -1))
            if start + length < horizon:
                states = self.predictor.planning_rollout(states, chunks[-1], generator).final_states.mean(dim=1)
        plan = th.cat(chunks, dim=1)[:, None].repeat(1, self.n_actor_plans, 1, 1)
        if self.n_actor_plans > 1:
            noise = th.randn(plan[:, 1:].shape, generator=generator, device=plan.device)
            plan[:, 1:] = (plan[:, 1:] + 0.1 * noise).clamp_(-1.0, 1.0)
        return plan

    @th.no_grad()
    def plan(
        self,
        observations: th.Tensor,
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        One MPC step: shift the warm start, optimise the plans, return the first action.

        :param observations: ``(n_envs, obs_dim)``
        :param warm_start: the planner's state of the previous timestep (not yet shifted)
        :param warm_start_mask: which envs have a warm start, ``(n_envs,)``
        :return: actions in [-1, 1] ``(n_envs, act_dim)`` and the planner's new state
        """
        if warm_start is not None:
            warm_start = self.planner.shift(warm_start, generator)
        actor_actions = extra_plans = None
        if self.uses_value and self.value_function.has_actor:
            if self.n_actor_plans:
                extra_plans = self.actor_plans(observations, generator)
            if self.actor_regularization:
                # the first actor plan starts with the actor's action at s_t
                actor_actions = (
                    extra_plans[:, 0, 0]
                    if extra_plans is not None
                    else self.value_function.actions(self.predictor.planning_states(observations))
                )
        return self.planner.optimize(
            lambda plans: self.score(observations, plans, generator, actor_actions),
            observations.shape[0],
            device=observations.device,
            warm_start=warm_start,
            warm_start_mask=warm_start_mask,
            generator=generator,
            extra_plans=extra_plans,
        )

    def scale_action(self, action: th.Tensor) -> th.Tensor:
        """Planner space [-1, 1] -> action space [low, high]."""
        return scale_action(action, self.action_low, self.action_high)

    def env_actions(self, action: th.Tensor) -> np.ndarray:
        """
        Planner space [-1, 1] -> what the env is given: ``scale_action`` as an array of the action space's dtype,
        clipped to its bounds (a float64 space's bounds need not be float32 numbers).

        :param action: ``(n_envs, act_dim)``
        :return: ``(n_envs, *action_space.shape)``
        """
        actions = self.scale_action(action).cpu().numpy().reshape((-1, *self.action_space.shape))
        space = self.action_space
        return np.clip(actions.astype(space.dtype, copy=False), space.low, space.high)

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
        :param state: the planner's warm start from the previous call (``planner.warm_start_shape(n_envs)``), or None
        :param episode_start: ``(n_envs,)``, where set the warm start is dropped
        :param deterministic: the same (parameters, observation, state) give the same action
        :return: actions in the action space and the new state
        """
        self.set_training_mode(False)
        # as SB3's policies: the Gymnasium API's (obs, info) from env.reset() is not an observation
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError(
                "observation is a tuple (obs, info), not an array: you are probably mixing the Gymnasium API with "
                "SB3's VecEnv API: `obs, info = env.reset()` (Gymnasium) vs `obs = vec_env.reset()` (VecEnv); pass obs"
            )
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        obs_tensor = obs_tensor.to(self.observation_dtype)
        if not th.isfinite(obs_tensor).all():
            raise ValueError("observation contains non-finite values (NaN or inf); the planner cannot act on it")
        n_envs = obs_tensor.shape[0]
        warm_start = warm_start_mask = None
        if state is not None:
            expected = self.planner.warm_start_shape(n_envs)
            if np.shape(state) != expected:
                raise ValueError(f"state must be the warm-start plans of shape {expected}, got {np.shape(state)}")
            warm_start = th.as_tensor(state, dtype=th.float32, device=self.device)
            if episode_start is not None:
                keep = ~np.asarray(episode_start, dtype=bool).reshape(-1)
                # an env whose episode starts plans from scratch: its old plans must not matter, not even to the seed
                keep_tensor = th.as_tensor(keep, device=self.device)
                warm_start = warm_start * keep_tensor.reshape(-1, *([1] * (warm_start.ndim - 1)))
                warm_start_mask = keep_tensor
                if not keep.any():
                    warm_start = warm_start_mask = None
        generator = self._generator(deterministic, obs_tensor, warm_start, warm_start_mask)
        actions, planner_state = self.plan(obs_tensor, warm_start, warm_start_mask, generator)
        actions = self.env_actions(actions)
        if not vectorized_env:
            actions = actions.squeeze(axis=0)
        return actions, planner_state.cpu().numpy()
