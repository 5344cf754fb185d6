"""The loop every MPC algorithm shares: on-policy data aggregation (paper Algorithm 1) around a predictor and a planner.

``MPCAlgorithm`` owns ``learn``, episode collection, the trajectory dataset D, the fit of a learned predictor (with
its rollback on divergence and optional holdout early stopping), ``train()`` (fit and log), logging and saving, as
SB3's ``OffPolicyAlgorithm`` does for SAC and TD3. A subclass (PCPMPC, PETS) says which predictor settings its
hyperparameters make (``_predictor_kwargs``) and which of its attributes set the planner's (``planner_arguments``).
"""

import copy
import inspect
import io
import math
import os
import pathlib
import sys
import time
from abc import abstractmethod
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize
from stable_baselines3.common.vec_env.patch_gym import _patch_env

from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.checks import check_bool, check_float, check_int
from sb3_mbrl.common.planners import Planner, resolve_planner
from sb3_mbrl.common.planning import check_planning_dtype, resolve_planning_dtype
from sb3_mbrl.common.policies import MPCPolicy, resolve_objective, resolve_predictor
from sb3_mbrl.common.predictors import Predictor
from sb3_mbrl.common.values import (
    TERMINAL_VALUES,
    ValueLearner,
    discounted_returns_to_go,
    make_value_learner,
    value_tail_steps,
)

SelfMPCAlgorithm = TypeVar("SelfMPCAlgorithm", bound="MPCAlgorithm")

# fit_schedule values: the paper's n_epochs passes over D, or gradient steps per new transition
FIT_SCHEDULES = ("epochs", "per_step")

# planner constructor argument -> the algorithm's argument that sets it (PCPMPC's and PETS's names)
PLANNER_ARGUMENTS = {
    "horizon": "horizon",
    "n_candidates": "n_candidates",
    "n_elites": "n_elites",
    "n_iterations": "cem_iterations",
    "candidate_std": "candidate_std",
}


# the parts of a learn() whose wall-clock is logged as time/<part>_s
TIME_PARTS = ("planning", "env", "fit", "value")


class MPCAlgorithm(BaseAlgorithm):
    """
    Model-predictive control trained by on-policy data aggregation: D starts with episodes of the random policy
    (open-loop plans from the planner's candidate distribution), then repeat {``train()``; collect
    ``episodes_per_iteration`` episodes with the planner on all envs; aggregate them into D}. With a predictor that
    does not learn (the simulator) there are no random episodes and nothing to fit.

    :param policy: the policy (``"MlpPolicy"``), or the env when it is the only argument
    :param env: env id, ``gym.Env`` or ``VecEnv`` (``n_envs >= 1``): 1-D Box observations, bounded Box actions
    :param predictor: the model, a name of ``sb3_mbrl.common.policies.PREDICTORS`` or a ``Predictor`` subclass
    :param planner: the optimiser over plans, a name of ``sb3_mbrl.common.planners.PLANNERS`` or a ``Planner``
    :param objective: what the planner maximises, a name of ``sb3_mbrl.common.objectives.OBJECTIVES``
    :param x_index: index of the x coordinate in the observation, for ``objective="x_progress"``
    :param planning_action_noise: std of Gaussian noise on the model's actions during planning only
    :param learning_rate: the predictor's learning rate, constant or schedule of the remaining progress
    :param episodes_per_iteration: M, planner episodes collected between two fits
    :param n_random_episodes: episodes of the random policy that start D
    :param n_epochs: passes over D's training samples per fit
    :param batch_size: samples per gradient step
    :param buffer_size: transitions kept in D; the oldest episodes are dropped beyond it
    :param validation_fraction: fraction of episodes held out to measure the validation errors
    :param early_stopping_patience: stop a fit when the loss on held-out episodes has not improved (by 1% of its
        magnitude) for this many epochs, and keep the parameters of its best epoch (mbrl-lib's patience); None:
        always ``n_epochs``
    :param fit_schedule: how long a fit is: ``"epochs"``, ``n_epochs`` passes over D's training samples (the
        paper's; a fit's cost grows with D); ``"per_step"``, ``fit_updates_per_step`` gradient steps per transition
        added to D since the last fit (the cost per env step does not grow with D), in rounds of one pass over D
        (at most) for the loss and early stopping; every fit continues from the last one's weights
    :param fit_updates_per_step: gradient steps per new transition with ``fit_schedule="per_step"``
    :param planning_dtype: the dtype the learned network plans in: ``"float32"`` (the default), ``"bfloat16"`` (a
        copy of the weights made once per fit; normalisation, the state update and the returns stay float32), or
        ``"auto"``: bfloat16 where the device multiplies it fast (a CPU with AMX or AVX-512 BF16, a CUDA device that
        supports it), float32 elsewhere
    :param compile_planning: compile the planning network with ``torch.compile`` (2-35 s once per process;
        logged as ``rollout/planning_compile_s``); the batch dimension is dynamic, so changing populations do not
        recompile

    :param terminal_value: what a plan's final state is worth beyond H (``sb3_mbrl.common.values``): None (nothing:
        the paper's objective), ``"sac"`` / ``"td3"`` (Q(s, pi(s)) of Stable-Baselines3's SAC / TD3 trained on D, the
        actor guiding the planner) or ``"td"`` (V(s) of the planner's own behaviour by n-step TD on D). With one,
        the objective is sum_k gamma^k r~_{t+k} + gamma^H V(s~_{t+H}), gamma the learner's
    :param value_kwargs: the value learner's settings: SAC's / TD3's constructor arguments (``gamma``,
        ``learning_rate``, ``batch_size``, ``tau``, ``policy_kwargs``...), or the TD learner's (``gamma``, ``n_steps``,
        ``learning_rate``, ``batch_size``, ``tau``, ``net_arch``)
    :param value_updates_per_step: the value learner's gradient steps per transition added to D, run after each fit
    :param value_learning_starts: transitions in D's training split before the value is first trained; until then
        plans are scored without it
    :param n_actor_plans: plans of the actor (SAC's or TD3's) among the first round's candidates (None: 1 with an
        actor, 0 without)
    :param actor_regularization: lambda of the penalty on a plan's first action for its squared distance from the
        actor's (0: none)
    """

    policy_aliases: ClassVar[dict[str, type[MPCPolicy]]] = {"MlpPolicy": MPCPolicy}
    policy: MPCPolicy
    # learn(total_timesteps=None) trains this many env steps
    default_total_timesteps: ClassVar[int] = 50_000
    # planner constructor argument -> the algorithm's attribute that sets it (see ``_planner_kwargs``)
    planner_arguments: ClassVar[dict[str, str]] = PLANNER_ARGUMENTS

    def __init__(
        self,
        policy: str | type[MPCPolicy] | GymEnv,
        env: GymEnv | str | None,
        predictor: str | type[Predictor] = "pcp",
        planner: str | type[Planner] = "cem",
        objective: str = "reward",
        x_index: int | None = None,
        planning_action_noise: float = 0.0,
        learning_rate: float | Schedule = 1e-3,
        episodes_per_iteration: int = 4,
        n_random_episodes: int = 5,
        n_epochs: int = 10,
        batch_size: int = 256,
        buffer_size: int = 1_000_000,
        validation_fraction: float = 0.1,
        early_stopping_patience: int | None = None,
        fit_schedule: str = "epochs",
        fit_updates_per_step: float = 0.5,
        planning_dtype: str = "float32",
        compile_planning: bool = False,
        terminal_value: str | None = None,
        value_kwargs: dict[str, Any] | None = None,
        value_updates_per_step: float = 1.0,
        value_learning_starts: int = 5_000,
        n_actor_plans: int | None = None,
        actor_regularization: float = 0.0,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
    ):
        if env is None and not (isinstance(policy, type) or policy in self.policy_aliases):
            policy, env = "MlpPolicy", policy
        self.predictor_class = resolve_predictor(predictor)
        self.planner_class = resolve_planner(planner)
        # x_progress with a predictor that does not know where x is needs the user's index of x in the observation
        needs_user_x_index = resolve_objective(objective).needs_x_index and self.predictor_class.own_x_index is None
        if needs_user_x_index and (isinstance(x_index, bool) or not isinstance(x_index, (int, np.integer))):
            raise ValueError(
                f"objective={objective!r} needs x_index, the int index of x in the observation, got {x_index!r}"
            )
        check_float("planning_action_noise", planning_action_noise)
        if not callable(learning_rate):
            check_float("learning_rate", learning_rate)
        check_int("episodes_per_iteration", episodes_per_iteration)
        check_int("n_random_episodes", n_random_episodes, minimum=0)
        check_int("n_epochs", n_epochs)
        check_int("batch_size", batch_size)
        check_int("buffer_size", buffer_size)
        check_float("validation_fraction", validation_fraction, below=1.0)
        if early_stopping_patience is not None:
            check_int("early_stopping_patience", early_stopping_patience)
        if fit_schedule not in FIT_SCHEDULES:
            raise ValueError(f"fit_schedule must be one of {FIT_SCHEDULES}, got {fit_schedule!r}")
        check_float("fit_updates_per_step", fit_updates_per_step)
        check_planning_dtype(planning_dtype)
        check_bool("compile_planning", compile_planning)
        if terminal_value is not None and terminal_value not in TERMINAL_VALUES:
            raise ValueError(f"terminal_value must be None or one of {list(TERMINAL_VALUES)}, got {terminal_value!r}")
        if terminal_value is None and value_kwargs:
            raise ValueError(f"value_kwargs={value_kwargs!r} is given but terminal_value is None")
        check_float("value_updates_per_step", value_updates_per_step)
        check_int("value_learning_starts", value_learning_starts, minimum=0)
        if env is not None:
            env = self.predictor_class.prepare_env(_make_env(env))
            _check_env(env, buffer_size)
            _check_spaces(type(self).__name__, env.observation_space, env.action_space)
            if needs_user_x_index and not 0 <= x_index < env.observation_space.shape[0]:
                raise ValueError(
                    f"x_index must be in [0, {env.observation_space.shape[0]}) for this observation space, got {x_index}"
                )

        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(spaces.Box,),
        )
        self.objective = objective
        self.x_index = x_index
        self.planning_action_noise = planning_action_noise
        # what the predictor reads off the training env (the simulator: how to rebuild it), saved with the model
        self.predictor_env_kwargs = self.predictor_class.kwargs_from_env(self.env) if env is not None else {}
        self.episodes_per_iteration = episodes_per_iteration
        self.n_random_episodes = n_random_episodes
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.buffer_size = buffer_size
        self.validation_fraction = validation_fraction
        self.early_stopping_patience = early_stopping_patience
        self.fit_schedule = fit_schedule
        self.fit_updates_per_step = fit_updates_per_step
        self.planning_dtype = planning_dtype
        self.compile_planning = compile_planning
        # D's transitions ever added when the last fit started (fit_schedule="per_step" fits on what came since)
        self._transitions_at_last_fit = 0
        self.terminal_value = terminal_value
        self.value_kwargs = dict(value_kwargs or {})
        self.value_updates_per_step = value_updates_per_step
        self.value_learning_starts = value_learning_starts
        self.n_actor_plans = n_actor_plans
        self.actor_regularization = actor_regularization
        # D's transitions ever added when the value was last trained (it trains on what came since)
        self._transitions_at_last_value_fit = 0
        # the value learner's gradient steps so far, saved with the model (the learner itself is rebuilt at load)
        self._value_n_updates = 0
        # wall-clock of the current learn() by part (planning, env steps, fits, the value's training): time/<part>_s
        self._seconds = dict.fromkeys(TIME_PARTS, 0.0)

    @abstractmethod
    def _predictor_kwargs(self) -> dict[str, Any]:
        """The predictor's constructor arguments this algorithm's hyperparameters make."""

    def _planner_kwargs(self) -> dict[str, Any]:
        """
        The planner's constructor arguments this algorithm's hyperparameters make (``planner_arguments``; ``horizon``
        among them): those the planner takes; one it does not take must be left at its default.
        """
        accepted = inspect.signature(self.planner_class).parameters
        defaults = inspect.signature(type(self).__init__).parameters
        kwargs = {}
        for planner_name, name in self.planner_arguments.items():
            value = getattr(self, name)
            if planner_name in accepted:
                kwargs[planner_name] = value
            elif value != defaults[name].default:
                raise ValueError(f"{name}={value!r} is not a setting of planner {self.planner_class.__name__}")
        return kwargs

    def train(self) -> None:
        """
        Between two collection phases: fit the predictor on D (``fit_predictor``), train the terminal value
        (``train_value``) and log their errors.
        """
        start = time.perf_counter()
        losses = self.fit_predictor()
        self._seconds["fit"] += time.perf_counter() - start
        self.logger.record("train/loss", losses[-1])
        self.logger.record("train/epochs", len(losses))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/dataset_transitions", self.replay_buffer.n_transitions)
        self.logger.record("train/dataset_mb", self.replay_buffer.nbytes / 1e6)
        for key, value in (self.validation_errors() or {}).items():
            self.logger.record(f"train/{key}", value)
        if self.value_learner is not None:
            start = time.perf_counter()
            self.train_value()
            self._seconds["value"] += time.perf_counter() - start
            for key, value in (self.value_errors() or {}).items():
                self.logger.record(f"value/{key}", value)

    def train_value(self) -> int:
        """
        ``value_updates_per_step`` gradient steps of the value learner per transition added to D since its last
        training, once D's training split holds ``value_learning_starts`` transitions (and a batch).

        :return: the gradient steps run
        """
        buffer = self.replay_buffer
        n_training = buffer.n_windows(1)
        if n_training < max(self.value_learning_starts, 1) or n_training < self.value_learner.batch_size:
            return 0
        added = buffer.n_transitions_added
        gradient_steps = math.ceil(self.value_updates_per_step * (added - self._transitions_at_last_value_fit))
        self._transitions_at_last_value_fit = added
        if gradient_steps > 0:
            self.value_learner.train(gradient_steps, self.logger)
            self._value_n_updates = self.value_learner.n_updates
        return gradient_steps

    @th.no_grad()
    def value_errors(self, n_episodes: int = 5) -> dict[str, float] | None:
        """
        How far the terminal value is from the discounted return the agent then earned, on the last ``n_episodes``
        held-out episodes of D: V(s_t) against G_t = sum_k gamma^k r_{t+k}, at every t of a terminated episode and
        at the t of a truncated one whose return-to-go is exact to 1% (``value_tail_steps``). None without a trained
        value or such states.

        :return: ``value_bias`` mean(V - G), ``value_abs_error`` mean ``|V - G|``, ``value_relative_error``
            mean ``|V - G|`` / mean ``|G|``, ``value_return`` mean G
        """
        value_function = self.policy.value_function
        if value_function is None or not value_function.ready:
            return None
        buffer, gamma = self.replay_buffer, self.policy.discount
        held_out = [i for i, validation in enumerate(buffer.is_validation) if validation][-n_episodes:]
        predicted, actual = [], []
        for index in held_out:
            states, _, rewards = buffer.episodes[index]
            usable = len(rewards) if buffer.terminated[index] else len(rewards) - value_tail_steps(gamma)
            if usable <= 0:
                continue
            states = th.as_tensor(states[:usable], device=self.device)
            predicted.append(value_function.values(states).cpu().numpy().astype(np.float64))
            actual.append(discounted_returns_to_go(rewards, gamma)[:usable])
        if not predicted:
            return None
        predicted, actual = np.concatenate(predicted), np.concatenate(actual)
        error = predicted - actual
        return {
            "value_bias": float(error.mean()),
            "value_abs_error": float(np.abs(error).mean()),
            "value_relative_error": float(np.abs(error).mean() / max(np.abs(actual).mean(), 1e-12)),
            "value_return": float(actual.mean()),
        }

    @property
    def predictor(self) -> Predictor:
        """The model the policy plans with (``predictor_class`` is the choice)."""
        return self.policy.predictor

    @property
    def planner(self) -> Planner:
        """The planner of the policy (``planner_class`` is the choice)."""
        return self.policy.planner

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)
        # the random policy's draws, from a stream of their own
        self._random_policy_generator = th.Generator()
        if self.seed is None:
            self._random_policy_generator.seed()
        else:
            self._random_policy_generator.manual_seed(self.seed)
        policy_kwargs = dict(self.policy_kwargs)
        predictor_kwargs = {**self._predictor_kwargs(), **self.predictor_env_kwargs}
        predictor_kwargs.update(policy_kwargs.pop("predictor_kwargs", {}))
        planner_kwargs = {**self._planner_kwargs(), **policy_kwargs.pop("planner_kwargs", {})}
        # the value learner first: the policy builds (and saves) the value it plans with from the learner's spec; the
        # policy checks the actor's settings (they need a value with an actor)
        self.value_learner: ValueLearner | None = None
        has_actor = False
        if self.terminal_value is not None:
            self.value_learner = make_value_learner(
                self.terminal_value,
                self.observation_space,
                self.action_space,
                self.device,
                self.seed,
                self.value_kwargs,
            )
            # a loaded model's learner counts on from the saved model's (TD3's actor updates keep their phase)
            self.value_learner.n_updates = self._value_n_updates
            value_class, value_class_kwargs = self.value_learner.value_function_spec()
            has_actor = value_class.has_actor
            policy_kwargs.update(
                value_function_class=value_class,
                value_function_kwargs=value_class_kwargs,
                discount=self.value_learner.gamma,
            )
        policy_kwargs.update(
            n_actor_plans=self.n_actor_plans if self.n_actor_plans is not None else int(has_actor),
            actor_regularization=self.actor_regularization,
        )
        self.policy = self.policy_class(
            self.observation_space,
            self.action_space,
            self.lr_schedule,
            predictor_class=self.predictor_class,
            predictor_kwargs=predictor_kwargs,
            planner_class=self.planner_class,
            planner_kwargs=planner_kwargs,
            objective=self.objective,
            x_index=self.x_index,
            planning_action_noise=self.planning_action_noise,
            # "auto" is resolved for the device the model is set up on (again at every load)
            planning_dtype=resolve_planning_dtype(self.planning_dtype, self.device),
            compile_planning=self.compile_planning,
            **policy_kwargs,
        ).to(self.device)
        self.replay_buffer = TrajectoryBuffer(
            self.policy.obs_dim, self.policy.act_dim, self.buffer_size, self.validation_fraction
        )
        if self.value_learner is not None:
            self.value_learner.attach(self.policy.value_function)
            self.value_learner.set_buffer(self.replay_buffer)
        self._plan_state: th.Tensor | None = None  # warm start of the envs being trained on
        self._open_episodes: list[dict[str, list]] | None = None

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        _check_env(env, self.buffer_size)
        super().set_env(env, force_reset)

    # ---------------------------------------------------------------- Algorithm 1
    def learn(
        self: SelfMPCAlgorithm,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMPCAlgorithm:
        """
        Algorithm 1: random-policy episodes first, then repeat {``train()``; collect ``episodes_per_iteration``
        episodes with the planner on all envs; aggregate them into D}.

        :param total_timesteps: env steps to train for (random episodes included); None: ``default_total_timesteps``
        :param callback: called once per VecEnv step; training stops when ``on_step()`` returns False
        :param log_interval: dump the logs every this many iterations
        :param tb_log_name: TensorBoard run name (default: the algorithm's class name)
        """
        if total_timesteps is None:
            total_timesteps = self.default_total_timesteps
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name or type(self).__name__, progress_bar
        )
        if reset_num_timesteps or self._open_episodes is None:
            self._start_open_episodes()
        self._seconds = dict.fromkeys(TIME_PARTS, 0.0)
        callback.on_training_start(locals(), globals())
        iteration = 0
        # D <- trajectories from the random policy
        missing_random = self.n_random_episodes - self.replay_buffer.n_episodes_added if self.policy.learns else 0
        continue_training = missing_random <= 0 or self.collect_episodes(
            callback, missing_random, total_timesteps, random_policy=True
        )
        while continue_training and self.num_timesteps < total_timesteps:
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            if self.policy.learns:
                self.train()
            # for m = 1..M: act with p_t = argmax r^(F_H(s_t, .)) and aggregate D <- D u episode
            continue_training = self.collect_episodes(callback, self.episodes_per_iteration, total_timesteps)
            iteration += 1
            if log_interval is not None and iteration % log_interval == 0:
                self.dump_logs(iteration)
        # episodes still running keep their data as truncated episodes; the next learn() continues from here
        self._close_open_episodes()
        callback.on_training_end()
        return self

    def fit_predictor(self) -> list[float]:
        """
        theta <- argmin E_D loss(batch) for ``n_epochs`` passes over D's training samples, by the predictor's own
        batches and loss (with ``early_stopping_patience``: until the held-out loss stops improving, then the best
        epoch's parameters). A fit whose loss turns non-finite is undone (parameters and optimizer state as before).

        :return: the mean training loss of each epoch run
        """
        buffer, policy, predictor = self.replay_buffer, self.policy, self.policy.predictor
        n_samples = predictor.n_training_samples(buffer)
        if n_samples == 0:
            raise RuntimeError(self._no_training_data_message())
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        last_good = copy.deepcopy((predictor.state_dict(), policy.optimizer.state_dict()))
        predictor.fit_normalizers(buffer, self._rng)
        stopper = _EarlyStopping(self, self.early_stopping_patience)
        added = buffer.n_transitions_added
        rounds = self._fit_rounds(n_samples, new_transitions=added - self._transitions_at_last_fit)
        self._transitions_at_last_fit = added
        losses, n_steps = [], 0
        for round_steps in rounds:
            epoch_loss = th.zeros((), device=self.device)
            for _ in range(round_steps):
                epoch_loss += predictor.gradient_step(
                    predictor.sample_batch(buffer, self.batch_size, self._rng), policy.optimizer
                )
            n_steps += round_steps
            losses.append(epoch_loss.item() / round_steps)
            if not np.isfinite(losses[-1]):
                predictor.load_state_dict(last_good[0])
                policy.optimizer.load_state_dict(last_good[1])
                raise RuntimeError(
                    f"the predictor's fit diverged (training loss {losses[-1]}); its parameters were restored to "
                    "those before this fit and training stopped. Lower learning_rate."
                )
            if stopper.should_stop():
                break
        stopper.restore_best()
        self._n_updates += n_steps
        policy.set_training_mode(False)
        return losses

    def _fit_rounds(self, n_samples: int, new_transitions: int) -> list[int]:
        """
        Gradient steps of each round of a fit (a round: one pass over D's ``n_samples`` training samples at most;
        the loss is reported and early stopping checked after each): ``n_epochs`` passes, or with
        ``fit_schedule="per_step"`` ceil(``fit_updates_per_step`` x ``new_transitions``) steps.
        """
        steps_per_pass = max(1, -(-n_samples // self.batch_size))
        if self.fit_schedule == "epochs":
            return [steps_per_pass] * self.n_epochs
        total = max(1, math.ceil(self.fit_updates_per_step * max(new_transitions, 0)))
        return [steps_per_pass] * (total // steps_per_pass) + (
            [total % steps_per_pass] if total % steps_per_pass else []
        )

    def _no_training_data_message(self) -> str:
        buffer = self.replay_buffer
        message = f"the dataset has no training sample for the predictor ({buffer.n_transitions} transitions"
        if buffer.n_episodes_added > len(buffer):
            return (
                f"{message}, the last {len(buffer)} episodes): buffer_size={self.buffer_size} keeps too few "
                "transitions to hold the episodes it needs; raise buffer_size"
            )
        return f"{message} in {len(buffer)} episodes); collect more episodes (n_random_episodes) first"

    @th.no_grad()
    def validation_errors(self) -> dict[str, float] | None:
        """The predictor's errors on the held-out episodes of D (None when there are none)."""
        return self.policy.predictor.validation_errors(self.replay_buffer)

    # ---------------------------------------------------------------- acting and collecting
    def collect_episodes(
        self, callback: BaseCallback, n_episodes: int, total_timesteps: int, random_policy: bool = False
    ) -> bool:
        """
        Step all envs until ``n_episodes`` episodes have ended (or ``total_timesteps`` is reached), adding each ended
        episode to D. Acts with the planner, or with the random policy (open-loop plans from the planner's C).

        :return: False when a callback asked to stop
        """
        assert self.env is not None
        callback.on_rollout_start()
        n_ended, planning_seconds, n_planned = 0, 0.0, 0
        while n_ended < n_episodes and self.num_timesteps < total_timesteps:
            if random_policy:
                actions = self._random_actions()
            else:
                start = time.perf_counter()
                observations = th.as_tensor(
                    np.asarray(self._last_obs), dtype=self.policy.observation_dtype, device=self.device
                ).reshape(self.n_envs, -1)
                mask = (
                    None if self._plan_state is None else ~th.as_tensor(self._last_episode_starts, device=self.device)
                )
                # the warm start stays on the device from one step to the next
                actions, self._plan_state = self.policy.plan(observations, self._plan_state, mask)
                planning_seconds += time.perf_counter() - start
                n_planned += 1
            start = time.perf_counter()
            new_obs, rewards, dones, infos = self.env.step(self.policy.env_actions(actions))
            self._seconds["env"] += time.perf_counter() - start
            self.num_timesteps += self.n_envs
            self._update_info_buffer(infos, dones)
            n_ended += self._record_step(actions.cpu().numpy(), new_obs, rewards, dones, infos)
            self._last_obs, self._last_episode_starts = new_obs, dones
            callback.update_locals(locals())
            if not callback.on_step():
                callback.on_rollout_end()
                return False
        self._seconds["planning"] += planning_seconds
        if n_planned:
            self.logger.record("rollout/planning_ms_per_step", 1000.0 * planning_seconds / n_planned)
            if self.compile_planning:
                self.logger.record("rollout/planning_compile_s", self.policy.predictor.planning_compile_seconds)
        callback.on_rollout_end()
        return True

    def _random_actions(self) -> th.Tensor:
        """Next action of each env's open-loop plan from C, ``(n_envs, act_dim)`` in [-1, 1]."""
        no_action = np.zeros(self.policy.act_dim, np.float32)
        previous = np.array([ep["actions"][-1] if ep["actions"] else no_action for ep in self._open_episodes])
        has_previous = th.as_tensor([bool(ep["actions"]) for ep in self._open_episodes])
        actions = self.policy.planner.sampler.next_actions(
            th.as_tensor(previous, dtype=th.float32), has_previous, self._random_policy_generator
        )
        return actions.to(self.device)

    def _record_step(self, actions, new_obs, rewards, dones, infos) -> int:
        """Append one VecEnv step to the open episodes; move ended ones into D. :return: episodes ended"""
        n_ended = 0
        for env_index, episode in enumerate(self._open_episodes):
            next_obs = infos[env_index]["terminal_observation"] if dones[env_index] else new_obs[env_index]
            if not (np.isfinite(next_obs).all() and np.isfinite(rewards[env_index])):
                raise ValueError(
                    f"env {env_index} returned a non-finite observation or reward at step {self.num_timesteps}; "
                    "training stopped and the episode was not added to the dataset"
                )
            episode["actions"].append(actions[env_index])
            episode["rewards"].append(rewards[env_index])
            episode["states"].append(next_obs)
            if dones[env_index]:
                terminated = not infos[env_index].get("TimeLimit.truncated", False)
                self.replay_buffer.add_episode(episode["states"], episode["actions"], episode["rewards"], terminated)
                self._open_episodes[env_index] = _open_episode(new_obs[env_index])
                n_ended += 1
        return n_ended

    def _start_open_episodes(self) -> None:
        observations = np.asarray(self._last_obs).reshape(self.n_envs, -1)
        if not np.isfinite(observations).all():
            raise ValueError("the env's reset returned a non-finite observation")
        self._open_episodes = [_open_episode(obs) for obs in observations]
        self._plan_state = None
        self._last_episode_starts = np.ones(self.n_envs, dtype=bool)

    def _open_segments(self) -> list[tuple[list, list, list]]:
        """The episodes under way so far: (states, actions, rewards) of each env's."""
        return [(episode["states"], episode["actions"], episode["rewards"]) for episode in self._open_episodes or []]

    def _close_open_episodes(self) -> None:
        for states, actions, rewards in self._open_segments():
            self.replay_buffer.add_episode(states, actions, rewards)
        if self._last_obs is not None:
            # the envs go on from their current observations as fresh segments
            self._open_episodes = [_open_episode(obs) for obs in np.asarray(self._last_obs)]

    def dump_logs(self, iteration: int = 0) -> None:
        """
        Write the logs (stdout, TensorBoard), as SB3's ``OnPolicyAlgorithm.dump_logs``; callbacks such as
        ``LogEveryNTimesteps`` call it without an iteration.

        :param iteration: iterations of Algorithm 1 so far in this ``learn``, logged as ``time/iterations`` when > 0
        """
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        if iteration > 0:
            self.logger.record("time/iterations", iteration, exclude="tensorboard")
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        if self.ep_success_buffer:
            # filled from info["is_success"] at episode ends (SB3's _update_info_buffer)
            self.logger.record("rollout/success_rate", safe_mean(self.ep_success_buffer))
        self.logger.record("time/fps", fps)
        for part, seconds in self._seconds.items():
            if part != "value" or self.value_learner is not None:
                self.logger.record(f"time/{part}_s", seconds)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    # ---------------------------------------------------------------- persistence
    def _excluded_save_params(self) -> list[str]:
        excluded = [
            "replay_buffer",
            "_rng",
            "_seconds",
            "_random_policy_generator",
            "_plan_state",
            "_open_episodes",
            "value_learner",
        ]
        return [*super()._excluded_save_params(), *excluded]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"] if self.policy.learns else ["policy"]
        variables: list[str] = []
        if self.value_learner is not None:
            # the value's networks are in the policy; its optimizers (and SAC's entropy coefficient) beside it
            learner_state_dicts, learner_variables = self.value_learner.torch_save_params()
            state_dicts += [f"value_learner.{name}" for name in learner_state_dicts]
            variables += [f"value_learner.{name}" for name in learner_variables]
        return state_dicts, variables

    @property
    def actor_model(self) -> BaseAlgorithm | None:
        """
        The value learner's SAC / TD3 (``terminal_value="sac"`` or ``"td3"``; else None): an SB3 model whose
        ``predict`` acts with the learned actor alone, far faster than planning (``evaluate_policy(model.actor_model,
        env)``).
        """
        return getattr(self.value_learner, "model", None)

    def save(self, path: str | pathlib.Path | io.BufferedIOBase, *args, **kwargs) -> None:
        """Save the model (``.zip``) atomically: an interrupted save leaves the previous file intact."""
        if isinstance(path, io.BufferedIOBase):
            return super().save(path, *args, **kwargs)
        final = _with_suffix(path, "zip")
        temporary = final.with_name(f".{final.name}.{os.getpid()}.tmp")
        super().save(temporary, *args, **kwargs)
        os.replace(temporary, final)

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Save the trajectory dataset D (``.pkl``), so that training can resume where it stopped: to a path
        atomically (an interrupted save leaves the previous file intact), or into an open binary file. Saved during
        ``learn`` (a checkpoint), it holds the episodes under way too, as truncated episodes (what ``learn`` makes of
        them at its end): a run resumed from it starts its episodes again and loses none of their transitions.
        """
        dataset = self.replay_buffer.with_episodes(self._open_segments()) if self._open_episodes else self.replay_buffer
        if isinstance(path, io.BufferedIOBase):
            return save_to_pkl(path, dataset, self.verbose)
        final = _with_suffix(path, "pkl")
        temporary = final.with_name(f".{final.name}.{os.getpid()}.tmp")
        save_to_pkl(temporary, dataset, self.verbose)
        os.replace(temporary, final)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """
        Load a trajectory dataset saved by ``save_replay_buffer``, from a path or an open binary file.
        ``truncate_last_traj`` is accepted for SB3's and the zoo's signature and has nothing to do: the dataset only
        ever holds whole (ended or truncated) episodes.
        """
        buffer = load_from_pkl(path, self.verbose)
        if not isinstance(buffer, TrajectoryBuffer):
            source = path if isinstance(path, (str, pathlib.Path)) else "the file"
            raise TypeError(f"{source} does not hold a TrajectoryBuffer but a {type(buffer).__name__}")
        if (buffer.obs_dim, buffer.act_dim) != (self.policy.obs_dim, self.policy.act_dim):
            raise ValueError(
                f"the dataset has obs_dim={buffer.obs_dim}, act_dim={buffer.act_dim}; "
                f"this model has {self.policy.obs_dim}, {self.policy.act_dim}"
            )
        self.replay_buffer = buffer
        if self.value_learner is not None:
            self.value_learner.set_buffer(buffer)


class _EarlyStopping:
    """
    Holdout early stopping of one fit (mbrl-lib's patience): the predictor's loss on a fixed sample of held-out
    windows after each epoch; stop after ``patience`` epochs without an improvement of 1% of its magnitude, and go
    back to the best epoch's parameters. Does nothing without ``patience`` or without held-out episodes.
    """

    def __init__(self, algorithm: "MPCAlgorithm", patience: int | None, n_windows: int = 2048):
        predictor, buffer = algorithm.policy.predictor, algorithm.replay_buffer
        self.predictor, self.patience = predictor, patience
        self.batch = None
        if patience is not None and buffer.n_windows(1, validation=True) > 0:
            self.batch = predictor.sample_batch(buffer, n_windows, np.random.default_rng(0), validation=True)
        self.best_loss, self.best_state, self.epochs_since_best = np.inf, None, 0

    def should_stop(self) -> bool:
        if self.batch is None:
            return False
        with th.no_grad():
            loss = self.predictor.loss(self.batch).item()
        if not np.isfinite(self.best_loss) or loss < self.best_loss - 0.01 * abs(self.best_loss):
            self.best_loss, self.epochs_since_best = loss, 0
            self.best_state = copy.deepcopy(self.predictor.state_dict())
            return False
        self.epochs_since_best += 1
        return self.epochs_since_best >= self.patience

    def restore_best(self) -> None:
        if self.best_state is not None and self.epochs_since_best > 0:
            self.predictor.load_state_dict(self.best_state)


def _open_episode(observation: np.ndarray) -> dict[str, list]:
    """An episode being collected, starting at ``observation``."""
    return {"states": [observation], "actions": [], "rewards": []}


def _with_suffix(path: str | pathlib.Path, suffix: str) -> pathlib.Path:
    path = pathlib.Path(path)
    return path if path.suffix else path.with_name(f"{path.name}.{suffix}")


def _make_env(env: GymEnv | str) -> GymEnv:
    if isinstance(env, str):
        import gymnasium as gym

        env = gym.make(env)
    return env if isinstance(env, VecEnv) else _patch_env(env)


def _check_env(env: GymEnv, buffer_size: int) -> None:
    """Refuse a ``VecNormalize``d env, and a ``buffer_size`` that cannot hold one whole episode."""
    if isinstance(env, VecEnv) and unwrap_vec_normalize(env) is not None:
        raise ValueError(
            "env: a VecNormalize'd env would put observations and rewards normalised by moving statistics into the "
            "dataset, so that old and new data disagree; MPC algorithms normalise inside their predictor. Pass the "
            "env without VecNormalize (rl-zoo3: normalize: false)"
        )
    spec = env.get_attr("spec")[0] if isinstance(env, VecEnv) else env.spec
    max_steps = getattr(spec, "max_episode_steps", None)
    if max_steps is not None and buffer_size < max_steps:
        raise ValueError(
            f"buffer_size={buffer_size} is smaller than one episode of this env (max_episode_steps={max_steps}): "
            f"the dataset could not hold a whole episode; use buffer_size >= {max_steps}"
        )


def _check_spaces(algorithm: str, observation_space: spaces.Space, action_space: spaces.Space) -> None:
    if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
        raise ValueError(f"env: {algorithm} needs a 1-D Box observation space, got {observation_space}")
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"env: {algorithm} needs a Box action space, got {action_space}")
    if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
        raise ValueError(f"env: {algorithm} needs a Box action space with finite bounds, got {action_space}")
