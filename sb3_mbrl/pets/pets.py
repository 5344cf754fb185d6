"""PETS: probabilistic ensembles with trajectory sampling (Chua et al. 2018), in the MPC loop of Algorithm 1."""

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch import nn

from sb3_mbrl.common.mpc_algorithm import MPCAlgorithm
from sb3_mbrl.common.planners import Planner
from sb3_mbrl.pets.policies import MlpPolicy, PETSPolicy


class PETS(MPCAlgorithm):
    """
    PETS ("Deep reinforcement learning in a handful of trials using probabilistic dynamics models", Chua et al.
    2018): a probabilistic ensemble of one-step (action-conditional) models, each on a bootstrap resample of D,
    planned with by trajectory sampling: ``n_particles`` particles per plan, each keeping its member for the whole
    plan (TS-inf, ``propagation="ts_inf"``) or drawing one per step (``"ts_1"``), the plan scored by the mean over
    its particles. The model is ``sb3_mbrl.common.ensemble.ProbabilisticEnsemblePCP`` with R=1; PCPMPC with
    ``predictor="pe_pcp"`` is the same ensemble of plan-conditional predictors (R > 1), which needs H / R
    applications per plan instead of H.

    Defaults: Chua et al.'s model (5 members of 4 x 200 swish units), 20 particles, TS-inf, H=30, a fit of 5 epochs
    after every episode; the planner is the package's CEM at the PCPMPC budget (N=50, K=5, 3 rounds).
    ``hyperparams/pets-paper.yml`` has Chua et al.'s CEM (population 500, 50 elites, 5 iterations, momentum 0.1),
    ``hyperparams/pets.yml`` CPU-practical settings.

    :param policy: the policy (``"MlpPolicy"``), or the env when it is the only argument
    :param env: env id, ``gym.Env`` or ``VecEnv`` (``n_envs >= 1``): 1-D Box observations, bounded Box actions
    :param horizon: H, planning horizon in steps (Chua et al. 30 on HalfCheetah)
    :param ensemble_size: E, members of the ensemble (Chua et al. 5)
    :param n_particles: P, particles per plan, a multiple of E (Chua et al. 20)
    :param propagation: ``"ts_inf"`` (a particle keeps its member) or ``"ts_1"`` (a new member every step)
    :param n_candidates: N, plans per CEM round (Chua et al. 500)
    :param n_elites: K, elites per round (Chua et al. 50)
    :param cem_iterations: CEM rounds per timestep (Chua et al. 5)
    :param candidate_std: step std of the correlated candidate distribution C, the random policy's too
    :param planner: the optimiser over plans, a name of ``sb3_mbrl.common.planners.PLANNERS`` or a ``Planner``
        subclass; settings of its own in ``policy_kwargs["planner_kwargs"]``
    :param objective: ``"reward"`` or ``"x_progress"`` (with ``x_index``)
    :param x_index: index of x in the observation, for ``objective="x_progress"``
    :param planning_action_noise: std of Gaussian noise on the model's actions during planning only
    :param episodes_per_iteration: planner episodes between two fits (Chua et al. 1)
    :param n_random_episodes: episodes of the random policy that start D (Chua et al. 1)
    :param n_epochs: passes over D per fit (Chua et al. 5)
    :param batch_size: transitions per gradient step (Chua et al. 32)
    :param learning_rate: Adam learning rate (Chua et al. 1e-3)
    :param buffer_size: transitions kept in D
    :param validation_fraction: fraction of episodes held out for the validation errors
    :param early_stopping_patience: end a fit after this many epochs without held-out improvement (None: never)
    :param fit_schedule: ``"epochs"``: each fit is ``n_epochs`` passes over D (the paper's); ``"per_step"``:
        ``fit_updates_per_step`` gradient steps per transition added since the last fit, whatever the size of D
    :param fit_updates_per_step: gradient steps per new transition with ``fit_schedule="per_step"``
    :param planning_dtype: ``"float32"`` (the default), ``"bfloat16"`` or ``"auto"`` (bfloat16 where the device
        multiplies it fast: AMX / AVX-512 BF16 CPUs, CUDA; else float32): the dtype of the network's planning copy,
        made once per fit (training, normalisation, state updates and returns stay float32)
    :param compile_planning: compile the planning network (``torch.compile``, 2-35 s once per process)
    :param terminal_value: a learned value of the plans' final states (docs: guide/value_guided): None (the
        paper's objective, H steps of reward), ``"sac"`` or ``"td3"`` (Stable-Baselines3's SAC / TD3 trained on D:
        Q(s, pi(s)) at s~_{t+H}, the actor's plan among the candidates), ``"td"`` (V(s) of the planner by n-step TD)
    :param value_kwargs: the value learner's settings (SAC's / TD3's constructor arguments: ``gamma``,
        ``learning_rate``, ``policy_kwargs``...; the TD learner's ``gamma``, ``n_steps``, ``net_arch``...)
    :param value_updates_per_step: the value learner's gradient steps per new transition of D
    :param value_learning_starts: transitions in D before the value is trained and used
    :param n_actor_plans: the actor's plans among the candidates (None: 1 with SAC / TD3)
    :param actor_regularization: penalty weight on the executed action's squared distance from the actor's
    :param predict_delta: predict s_{t+1} - s_t (as Chua et al.)
    :param policy_kwargs: ``net_arch`` (default ``[200] * 4``), ``activation_fn`` (default SiLU, "swish"),
        ``optimizer_class``, ``optimizer_kwargs``, ``pessimism``; ``predictor_kwargs`` (``probabilistic``,
        ``bootstrap``, ``sample``) and ``planner_kwargs`` on top of the settings above
    :param stats_window_size: episodes averaged for ``rollout/ep_rew_mean``
    :param tensorboard_log: TensorBoard log folder (None: no TensorBoard)
    :param verbose: 0 silent, 1 training summaries
    :param seed: seed of the random generators
    :param device: torch device of the ensemble and planner
    """

    policy_aliases: ClassVar[dict[str, type[PETSPolicy]]] = {"MlpPolicy": MlpPolicy}

    def __init__(
        self,
        policy: str | type[PETSPolicy] | GymEnv = "MlpPolicy",
        env: GymEnv | str | None = None,
        horizon: int = 30,
        ensemble_size: int = 5,
        n_particles: int = 20,
        propagation: str = "ts_inf",
        n_candidates: int = 50,
        n_elites: int = 5,
        cem_iterations: int = 3,
        candidate_std: float = 0.2,
        planner: str | type[Planner] = "cem",
        objective: str = "reward",
        x_index: int | None = None,
        planning_action_noise: float = 0.0,
        episodes_per_iteration: int = 1,
        n_random_episodes: int = 1,
        n_epochs: int = 5,
        batch_size: int = 32,
        learning_rate: float | Schedule = 1e-3,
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
        predict_delta: bool = True,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        self.horizon = horizon
        self.ensemble_size = ensemble_size
        self.n_particles = n_particles
        self.propagation = propagation
        self.n_candidates = n_candidates
        self.n_elites = n_elites
        self.cem_iterations = cem_iterations
        self.candidate_std = candidate_std
        self.predict_delta = predict_delta
        policy_kwargs = {"net_arch": [200] * 4, "activation_fn": nn.SiLU, **(policy_kwargs or {})}
        super().__init__(
            policy,
            env,
            predictor="pe_pcp",
            planner=planner,
            objective=objective,
            x_index=x_index,
            planning_action_noise=planning_action_noise,
            learning_rate=learning_rate,
            episodes_per_iteration=episodes_per_iteration,
            n_random_episodes=n_random_episodes,
            n_epochs=n_epochs,
            batch_size=batch_size,
            buffer_size=buffer_size,
            validation_fraction=validation_fraction,
            early_stopping_patience=early_stopping_patience,
            fit_schedule=fit_schedule,
            fit_updates_per_step=fit_updates_per_step,
            planning_dtype=planning_dtype,
            compile_planning=compile_planning,
            terminal_value=terminal_value,
            value_kwargs=value_kwargs,
            value_updates_per_step=value_updates_per_step,
            value_learning_starts=value_learning_starts,
            n_actor_plans=n_actor_plans,
            actor_regularization=actor_regularization,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            seed=seed,
            device=device,
        )
        if _init_setup_model:
            self._setup_model()

    def _predictor_kwargs(self) -> dict[str, Any]:
        # f_1: the ensemble of one-step models
        return {
            "plan_range": 1,
            "horizon": self.horizon,
            "predict_delta": self.predict_delta,
            "ensemble_size": self.ensemble_size,
            "n_particles": self.n_particles,
            "propagation": self.propagation,
        }
