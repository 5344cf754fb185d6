"""PCPMPC: on-policy data aggregation with a plan-conditional predictor and CEM-MPC (paper Algorithm 1)."""

import copy
import io
import os
import pathlib
import sys
import time
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.patch_gym import _patch_env

from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.simulator import PhysicsStateObservation
from sb3_mbrl.pcpmpc.policies import OBJECTIVES, PREDICTORS, PCPMPCPolicy

SelfPCPMPC = TypeVar("SelfPCPMPC", bound="PCPMPC")


class PCPMPC(BaseAlgorithm):
    """
    Plan-conditional predictor with CEM model-predictive control, trained by on-policy data aggregation
    ("Understanding the asymptotic performance of model-based RL methods", Algorithm 1).

    ``PCPMPC("Swimmer-v5")`` and ``PCPMPC("MlpPolicy", "Swimmer-v5")`` are the same thing.

    ``PCPMPC("HalfCheetah-v5", predictor="mujoco")`` plans with the simulator itself (ground-truth MPC, paper 3.2):
    it acts well from the start and ``learn`` collects planner episodes without fitting anything. The planner reads
    the simulator's state from the observation: env ids and ``gym.Env`` s are wrapped in ``PhysicsStateObservation``
    here; a ``VecEnv`` must be built with it (``make_vec_env(id, wrapper_class=PhysicsStateObservation)``), and so
    must any env given to ``evaluate_policy`` or the zoo's ``enjoy`` (``env_wrapper`` in the hyperparameters).

    :param policy: the policy (``"MlpPolicy"``), or the env when it is the only argument
    :param env: env id, ``gym.Env`` or ``VecEnv`` (``n_envs >= 1``): 1-D Box observations, bounded Box actions
    :param plan_range: R, steps predicted by one application of f_R (paper: 50 Swimmer, 5 HalfCheetah; 1 = ACP)
    :param horizon: H, planning horizon in steps (paper: 100 Swimmer, 20 HalfCheetah)
    :param n_candidates: N, plans per CEM round (paper 50)
    :param n_elites: K, plans kept per round and warm-started at the next timestep (paper 5)
    :param cem_iterations: CEM scoring rounds per timestep (paper 3)
    :param candidate_std: step std of the correlated candidate distribution C (paper 0.2)
    :param objective: ``"reward"``: maximise the predicted sum of env rewards over H (any env);
        ``"x_progress"``: the paper's sparse objective r^(s_{t+H}) = s~_{t+H}[x_index]
    :param x_index: index of the x coordinate in the observation, for ``objective="x_progress"`` (MuJoCo locomotion
        envs need ``exclude_current_positions_from_observation=False``; then it is 0); the simulator uses qpos[0]
    :param predictor: the model, ``"pcp"`` (plan-conditional predictor) or ``"mujoco"`` (the simulator, exact)
    :param planning_action_noise: std of Gaussian noise on the model's actions during planning only, in [-1, 1]
        units (the paper's handicap of the simulator on HalfCheetah, 3.2 footnote 3); 0: none
    :param episodes_per_iteration: M, planner episodes collected between two fits (paper 100)
    :param n_random_episodes: episodes of the random policy (plans from C, open loop) that start the dataset D
    :param n_epochs: passes over the training windows per fit (paper 10)
    :param batch_size: windows per gradient step
    :param learning_rate: AMSGrad learning rate, constant or schedule of the remaining progress
    :param buffer_size: transitions kept in D; the oldest episodes are dropped beyond it
    :param validation_fraction: fraction of episodes held out to measure the validation loss
    :param predict_delta: predict s_{t+R} - s_t (the paper predicts the raw state s_{t+R})
    :param policy_kwargs: ``net_arch`` (default ``[256, 256, 256]``; paper nine layers of 1000), ``activation_fn``
        (default SELU, as the paper), ``optimizer_class``, ``optimizer_kwargs``
    :param stats_window_size: episodes averaged for ``rollout/ep_rew_mean``
    :param tensorboard_log: TensorBoard log folder (None: no TensorBoard)
    :param verbose: 0 silent, 1 training summaries
    :param seed: seed of the random generators
    :param device: torch device of the predictor and planner (``"auto"``: GPU if available)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": PCPMPCPolicy}
    policy: PCPMPCPolicy
    # learn(total_timesteps=None) trains this many env steps
    default_total_timesteps: ClassVar[int] = 50_000

    def __init__(
        self,
        policy: str | type[PCPMPCPolicy] | GymEnv = "MlpPolicy",
        env: GymEnv | str | None = None,
        plan_range: int = 50,
        horizon: int = 100,
        n_candidates: int = 50,
        n_elites: int = 5,
        cem_iterations: int = 3,
        candidate_std: float = 0.2,
        objective: str = "reward",
        x_index: int | None = None,
        predictor: str = "pcp",
        planning_action_noise: float = 0.0,
        episodes_per_iteration: int = 4,
        n_random_episodes: int = 5,
        n_epochs: int = 10,
        batch_size: int = 256,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        validation_fraction: float = 0.1,
        predict_delta: bool = True,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if env is None and not (isinstance(policy, type) or policy in self.policy_aliases):
            policy, env = "MlpPolicy", policy
        _check_positive(plan_range=plan_range, horizon=horizon, n_candidates=n_candidates)
        _check_positive(cem_iterations=cem_iterations, n_epochs=n_epochs, batch_size=batch_size)
        _check_positive(episodes_per_iteration=episodes_per_iteration, buffer_size=buffer_size)
        if not 1 <= n_elites <= n_candidates:
            raise ValueError(f"n_elites must be in [1, n_candidates={n_candidates}], got {n_elites}")
        if n_random_episodes < 0:
            raise ValueError(f"n_random_episodes must be >= 0, got {n_random_episodes}")
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
        if predictor not in PREDICTORS:
            raise ValueError(f"predictor must be one of {PREDICTORS}, got {predictor!r}")
        if not (np.isfinite(planning_action_noise) and planning_action_noise >= 0):
            raise ValueError(f"planning_action_noise must be a finite std >= 0, got {planning_action_noise}")
        if objective == "x_progress" and predictor != "mujoco" and not isinstance(x_index, (int, np.integer)):
            raise ValueError(
                f"objective='x_progress' needs x_index, the int index of x in the observation, got {x_index!r}"
            )
        if env is not None:
            env = _make_env(env, predictor)
            _check_spaces(
                env.observation_space, env.action_space, objective, None if predictor == "mujoco" else x_index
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
        self.plan_range = plan_range
        self.horizon = horizon
        self.n_candidates = n_candidates
        self.n_elites = n_elites
        self.cem_iterations = cem_iterations
        self.candidate_std = candidate_std
        self.objective = objective
        self.x_index = x_index
        self.predictor = predictor
        self.planning_action_noise = planning_action_noise
        # how to rebuild the simulated env, saved with the model
        self.simulator_env = (
            self.env.get_attr("simulator_env")[0] if predictor == "mujoco" and env is not None else None
        )
        self.episodes_per_iteration = episodes_per_iteration
        self.n_random_episodes = n_random_episodes
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.buffer_size = buffer_size
        self.validation_fraction = validation_fraction
        self.predict_delta = predict_delta
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)
        self.policy = self.policy_class(
            self.observation_space,
            self.action_space,
            self.lr_schedule,
            plan_range=self.plan_range,
            horizon=self.horizon,
            n_candidates=self.n_candidates,
            n_elites=self.n_elites,
            cem_iterations=self.cem_iterations,
            candidate_std=self.candidate_std,
            objective=self.objective,
            x_index=self.x_index,
            predictor=self.predictor,
            predict_delta=self.predict_delta,
            simulator_env=self.simulator_env,
            planning_action_noise=self.planning_action_noise,
            **self.policy_kwargs,
        ).to(self.device)
        self.replay_buffer = TrajectoryBuffer(
            self.policy.obs_dim, self.policy.act_dim, self.buffer_size, self.validation_fraction
        )
        self._plan_state: th.Tensor | None = None  # warm start of the envs being trained on
        self._open_episodes: list[dict[str, list]] | None = None

    # ---------------------------------------------------------------- Algorithm 1
    def learn(
        self: SelfPCPMPC,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PCPMPC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPCPMPC:
        """
        Algorithm 1: random-policy episodes first, then repeat {fit f_R for ``n_epochs``; collect
        ``episodes_per_iteration`` episodes with the planner on all envs; aggregate them into D}. With the simulator
        as the model there is nothing to fit: no random episodes, only planner episodes aggregated into D.

        :param total_timesteps: env steps to train for (random episodes included); None: ``default_total_timesteps``
        :param callback: called once per VecEnv step; training stops when ``on_step()`` returns False
        :param log_interval: dump the logs every this many iterations
        """
        if total_timesteps is None:
            total_timesteps = self.default_total_timesteps
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        if reset_num_timesteps or self._open_episodes is None:
            self._start_open_episodes()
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
                self.train()  # theta <- argmin E_D ||f_R(s_t, a_t..a_{t+R-1}) - s_{t+R}||^2
            # for m = 1..M: act with p_t = argmax r^(F_H(s_t, .)) and aggregate D <- D u episode
            continue_training = self.collect_episodes(callback, self.episodes_per_iteration, total_timesteps)
            iteration += 1
            if log_interval is not None and iteration % log_interval == 0:
                self.dump_logs(iteration)
        # episodes still running keep their data as truncated episodes; the next learn() continues from here
        self._close_open_episodes()
        callback.on_training_end()
        return self

    def train(self) -> None:
        """Fit f_R for ``n_epochs`` on the training windows of D with AMSGrad, then measure the validation loss."""
        buffer, policy, predictor = self.replay_buffer, self.policy, self.policy.predictor
        lengths = policy.window_lengths
        n_windows = buffer.n_windows(min(lengths))
        if n_windows == 0:
            raise RuntimeError(f"the dataset has no window of {min(lengths)} steps to fit the predictor on")
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        last_good = copy.deepcopy((predictor.state_dict(), policy.optimizer.state_dict()))
        states, _, _, next_states, reward_sums = self._sample_windows(min(n_windows, 20_000), validation=False)
        predictor.fit_normalizers(self._tensor(buffer.states()), states, next_states, reward_sums)
        n_batches = max(1, -(-n_windows // self.batch_size))
        losses = []
        for _ in range(self.n_epochs):
            epoch_loss = th.zeros((), device=self.device)
            for _ in range(n_batches):
                loss = self._window_loss(self._sample_windows(self.batch_size, validation=False))
                policy.optimizer.zero_grad()
                loss.backward()
                policy.optimizer.step()
                epoch_loss += loss.detach()
            losses.append(epoch_loss.item() / n_batches)
            if not np.isfinite(losses[-1]):
                predictor.load_state_dict(last_good[0])
                policy.optimizer.load_state_dict(last_good[1])
                raise RuntimeError(
                    f"the predictor's fit diverged (training loss {losses[-1]}); its parameters were restored to "
                    "those before this fit and training stopped. Lower learning_rate."
                )
        self._n_updates += self.n_epochs * n_batches
        policy.set_training_mode(False)
        self.logger.record("train/loss", losses[-1])
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/dataset_transitions", buffer.n_transitions)
        for key, value in (self.validation_errors() or {}).items():
            self.logger.record(f"train/{key}", value)

    @th.no_grad()
    def validation_errors(self, n_windows: int = 4096) -> dict[str, float] | None:
        """
        Errors of the model on held-out episodes (fixed samples of windows), None when there are none:
        ``val_loss``, the training loss of f_R; ``val_state_error``, the mean squared error of s~_{t+R'} in units of
        the state's std, which compares predictors whatever their target (``predict_delta`` or not); and over whole
        plans of H steps, F_H's ``val_horizon_state_error`` and (reward objective) ``val_horizon_return_error``,
        the mean absolute error of the predicted return.
        """
        buffer, predictor = self.replay_buffer, self.policy.predictor
        if buffer.n_windows(min(self.policy.window_lengths), validation=True) == 0:
            return None
        windows = self._sample_windows(n_windows, validation=True, rng=np.random.default_rng(0))
        states, actions, n_steps, next_states, _ = windows
        predicted_states, _ = predictor(states, actions, n_steps)
        errors = {
            "val_loss": self._window_loss(windows).item(),
            "val_state_error": self._scaled_state_error(predicted_states, next_states),
        }
        if buffer.n_windows(self.horizon, validation=True) > 0:
            states, plans, _, final_states, returns = self._sample_windows(
                n_windows, validation=True, rng=np.random.default_rng(1), window_length=self.horizon
            )
            predicted_final_states, predicted_returns = predictor.rollout(states, plans)
            errors["val_horizon_state_error"] = self._scaled_state_error(predicted_final_states, final_states)
            if predicted_returns is not None:
                errors["val_horizon_return_error"] = (predicted_returns - returns).abs().mean().item()
        return errors

    def _scaled_state_error(self, predicted: th.Tensor, true: th.Tensor) -> float:
        """Mean squared error of states in units of each dimension's std."""
        return ((predicted - true) / self.policy.predictor.obs_normalizer.std).pow(2).mean().item()

    def _sample_windows(
        self,
        batch_size: int,
        validation: bool,
        rng: np.random.Generator | None = None,
        window_length: int | None = None,
    ) -> tuple[th.Tensor, ...]:
        """
        Windows of D as tensors: f_R's training windows (R' from ``policy.window_lengths``, padded to R), or with
        ``window_length`` whole plans of exactly that many steps.
        """
        plan_range, lengths = (
            (self.plan_range, self.policy.window_lengths) if window_length is None else (window_length, [window_length])
        )
        samples = self.replay_buffer.sample_windows(
            batch_size, plan_range, lengths, self._rng if rng is None else rng, validation
        )
        return tuple(self._tensor(array) for array in samples)

    def _window_loss(self, windows: tuple[th.Tensor, ...]) -> th.Tensor:
        states, actions, n_steps, next_states, reward_sums = windows
        predictor = self.policy.predictor
        prediction = predictor.forward_normalized(states, actions, n_steps)
        return th.nn.functional.mse_loss(prediction, predictor.normalized_targets(states, next_states, reward_sums))

    def _tensor(self, array: np.ndarray) -> th.Tensor:
        tensor = th.as_tensor(array, device=self.device)
        return tensor.float() if tensor.is_floating_point() else tensor

    # ---------------------------------------------------------------- acting and collecting
    def collect_episodes(
        self, callback: BaseCallback, n_episodes: int, total_timesteps: int, random_policy: bool = False
    ) -> bool:
        """
        Step all envs until ``n_episodes`` episodes have ended (or ``total_timesteps`` is reached), adding each ended
        episode to D. Acts with the planner, or with the random policy (open-loop plans from C).

        :return: False when a callback asked to stop
        """
        assert self.env is not None
        callback.on_rollout_start()
        n_ended, planning_seconds, n_planned = 0, 0.0, 0
        while n_ended < n_episodes and self.num_timesteps < total_timesteps:
            if random_policy:
                actions = self._tensor(self._random_actions())
            else:
                start = time.perf_counter()
                observations = th.as_tensor(
                    np.asarray(self._last_obs), dtype=self.policy.observation_dtype, device=self.device
                ).reshape(self.n_envs, -1)
                mask = None if self._plan_state is None else ~self._tensor(self._last_episode_starts)
                # the elites stay on the device from one step to the next
                actions, self._plan_state = self.policy.plan(observations, self._plan_state, mask)
                planning_seconds += time.perf_counter() - start
                n_planned += 1
            env_actions = self.policy.scale_action(actions).cpu().numpy()
            new_obs, rewards, dones, infos = self.env.step(env_actions.reshape(self.n_envs, *self.action_space.shape))
            self.num_timesteps += self.n_envs
            self._update_info_buffer(infos, dones)
            n_ended += self._record_step(actions.cpu().numpy(), new_obs, rewards, dones, infos)
            self._last_obs, self._last_episode_starts = new_obs, dones
            callback.update_locals(locals())
            if not callback.on_step():
                callback.on_rollout_end()
                return False
        if n_planned:
            self.logger.record("rollout/planning_ms_per_step", 1000.0 * planning_seconds / n_planned)
        callback.on_rollout_end()
        return True

    def _random_actions(self) -> np.ndarray:
        """Next action of each env's open-loop plan from C, ``(n_envs, act_dim)`` in [-1, 1]."""
        no_action = np.full(self.policy.act_dim, np.nan)
        previous = np.array([ep["actions"][-1] if ep["actions"] else no_action for ep in self._open_episodes])
        fresh = self._rng.uniform(-1.0, 1.0, size=previous.shape)
        walked = np.clip(previous + self.candidate_std * self._rng.standard_normal(previous.shape), -1.0, 1.0)
        return np.where(np.isnan(previous), fresh, walked).astype(np.float32)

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
                self.replay_buffer.add_episode(episode["states"], episode["actions"], episode["rewards"])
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

    def _close_open_episodes(self) -> None:
        for episode in self._open_episodes or []:
            self.replay_buffer.add_episode(episode["states"], episode["actions"], episode["rewards"])
        if self._last_obs is not None:
            # the envs go on from their current observations as fresh segments
            self._open_episodes = [_open_episode(obs) for obs in np.asarray(self._last_obs)]

    def dump_logs(self, iteration: int) -> None:
        """Write the iteration's logs (stdout, TensorBoard)."""
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        self.logger.record("time/iterations", iteration, exclude="tensorboard")
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    # ---------------------------------------------------------------- persistence
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "replay_buffer", "_rng", "_plan_state", "_open_episodes"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"] if self.policy.learns else ["policy"], []

    def save(self, path: str | pathlib.Path | io.BufferedIOBase, *args, **kwargs) -> None:
        """Save the model (``.zip``) atomically: an interrupted save leaves the previous file intact."""
        if isinstance(path, io.BufferedIOBase):
            return super().save(path, *args, **kwargs)
        final = _with_suffix(path, "zip")
        temporary = final.with_name(f".{final.name}.{os.getpid()}.tmp")
        super().save(temporary, *args, **kwargs)
        os.replace(temporary, final)

    def save_replay_buffer(self, path: str | pathlib.Path) -> None:
        """Save the trajectory dataset D (``.pkl``) atomically, so that training can resume where it stopped."""
        final = _with_suffix(path, "pkl")
        temporary = final.with_name(f".{final.name}.{os.getpid()}.tmp")
        save_to_pkl(temporary, self.replay_buffer, self.verbose)
        os.replace(temporary, final)

    def load_replay_buffer(self, path: str | pathlib.Path, truncate_last_traj: bool = True) -> None:
        """
        Load a trajectory dataset saved by ``save_replay_buffer``. ``truncate_last_traj`` is accepted for SB3's and
        the zoo's signature and has nothing to do: the dataset only ever holds whole (ended or truncated) episodes.
        """
        buffer = load_from_pkl(path, self.verbose)
        if not isinstance(buffer, TrajectoryBuffer):
            raise TypeError(f"{path} does not hold a TrajectoryBuffer but a {type(buffer).__name__}")
        if (buffer.obs_dim, buffer.act_dim) != (self.policy.obs_dim, self.policy.act_dim):
            raise ValueError(
                f"the dataset has obs_dim={buffer.obs_dim}, act_dim={buffer.act_dim}; "
                f"this model has {self.policy.obs_dim}, {self.policy.act_dim}"
            )
        self.replay_buffer = buffer


def _open_episode(observation: np.ndarray) -> dict[str, list]:
    """An episode being collected, starting at ``observation``."""
    return {"states": [observation], "actions": [], "rewards": []}


def _with_suffix(path: str | pathlib.Path, suffix: str) -> pathlib.Path:
    path = pathlib.Path(path)
    return path if path.suffix else path.with_name(f"{path.name}.{suffix}")


def _check_positive(**values: int) -> None:
    for name, value in values.items():
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")


def _make_env(env: GymEnv | str, predictor: str) -> GymEnv:
    if isinstance(env, str):
        import gymnasium as gym

        env = gym.make(env)
    if isinstance(env, VecEnv):
        if predictor == "mujoco" and not all(env.env_is_wrapped(PhysicsStateObservation)):
            raise ValueError(
                "env: predictor='mujoco' reads the simulator's state from the observation; build the VecEnv with "
                "make_vec_env(env_id, wrapper_class=sb3_mbrl.common.simulator.PhysicsStateObservation)"
            )
        return env
    env = _patch_env(env)
    if predictor == "mujoco" and not is_wrapped(env, PhysicsStateObservation):
        env = PhysicsStateObservation(env)
    return env


def _check_spaces(observation_space: spaces.Space, action_space: spaces.Space, objective: str, x_index: int | None):
    if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
        raise ValueError(f"env: PCPMPC needs a 1-D Box observation space, got {observation_space}")
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"env: PCPMPC needs a Box action space, got {action_space}")
    if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
        raise ValueError(f"env: PCPMPC needs a Box action space with finite bounds, got {action_space}")
    if objective == "x_progress" and x_index is not None and not 0 <= x_index < observation_space.shape[0]:
        raise ValueError(
            f"x_index must be in [0, {observation_space.shape[0]}) for this observation space, got {x_index}"
        )
