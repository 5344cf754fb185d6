"""PCPMPC: on-policy data aggregation with a plan-conditional predictor and CEM-MPC (paper Algorithm 1)."""

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_mbrl.common.mpc_algorithm import MPCAlgorithm
from sb3_mbrl.common.planners import Planner
from sb3_mbrl.common.predictors import Predictor
from sb3_mbrl.pcpmpc.policies import MlpPolicy, PCPMPCPolicy


class PCPMPC(MPCAlgorithm):
    """
    Plan-conditional predictor with CEM model-predictive control, trained by on-policy data aggregation
    ("Understanding the asymptotic performance of model-based RL methods", Algorithm 1).

    ``PCPMPC("Swimmer-v5")`` and ``PCPMPC("MlpPolicy", "Swimmer-v5")`` are the same thing. The defaults (R=5, H=30)
    learn on any continuous-control env; the paper's long plans are per-env settings (``hyperparams/pcpmpc.yml``:
    Swimmer R=50, H=100; ``hyperparams/pcpmpc-paper.yml``: the paper's whole configuration).

    ``PCPMPC("HalfCheetah-v5", predictor="mujoco")`` plans with the simulator itself (ground-truth MPC, paper 3.2):
    it acts well from the start and ``learn`` collects planner episodes without fitting anything. The planner reads
    the simulator's state from the observation: env ids and ``gym.Env`` s are wrapped in ``PhysicsStateObservation``
    here; a ``VecEnv`` must be built with it (``make_vec_env(id, wrapper_class=PhysicsStateObservation)``), and so
    must any env given to ``evaluate_policy`` or the zoo's ``enjoy`` (``env_wrapper`` in the hyperparameters).

    Episodes that end by termination (Hopper, Walker2d, the pendulums) are training data up to their terminal
    state, the predictor learns where plans terminate, and the reward objective stops counting there.

    :param policy: the policy (``"MlpPolicy"``), or the env when it is the only argument
    :param env: env id, ``gym.Env`` or ``VecEnv`` (``n_envs >= 1``): 1-D Box observations, bounded Box actions
    :param plan_range: R, steps predicted by one application of f_R (paper: 50 Swimmer, 5 HalfCheetah; 1 = ACP)
    :param horizon: H, planning horizon in steps (paper: 100 Swimmer, 20 HalfCheetah)
    :param n_candidates: N, plans per CEM round (paper 50); iCEM's first population; random shooting's plans
    :param n_elites: K, plans kept per round and warm-started at the next timestep (paper 5); not for random shooting
    :param cem_iterations: CEM scoring rounds per timestep (paper 3); iCEM's iterations; not for random shooting
    :param candidate_std: step std of the correlated candidate distribution C (paper 0.2), the random policy's too
    :param objective: ``"reward"``: maximise the predicted sum of env rewards over H (any env);
        ``"x_progress"``: the paper's sparse objective r^(s_{t+H}) = s~_{t+H}[x_index] - s_t[x_index]
    :param x_index: index of the x coordinate in the observation, for ``objective="x_progress"`` (MuJoCo locomotion
        envs need ``exclude_current_positions_from_observation=False``; then it is 0); the simulator uses qpos[0]
    :param predictor: the model, ``"pcp"`` (plan-conditional predictor), ``"pe_pcp"`` (a probabilistic ensemble of
        them, planned with by trajectory sampling; ``ensemble_size``, ``n_particles``, ``propagation``... in
        ``policy_kwargs["predictor_kwargs"]``), ``"mujoco"`` (the simulator, exact), or a ``Predictor`` subclass
    :param planner: the optimiser over plans, ``"cem"`` (the paper's), ``"icem"`` (Pinneri et al. 2020),
        ``"random_shooting"`` (Nagabandi et al. 2017), or a ``Planner`` subclass; settings of its own (iCEM's
        ``noise_beta``...) go in ``policy_kwargs["planner_kwargs"]``
    :param planning_action_noise: std of Gaussian noise on the model's actions during planning only, in [-1, 1]
        units (the paper's handicap of the simulator on HalfCheetah, 3.2 footnote 3); 0: none
    :param episodes_per_iteration: M, planner episodes collected between two fits (paper 100)
    :param n_random_episodes: episodes of the random policy (plans from C, open loop) that start the dataset D
    :param n_epochs: passes over the training windows per fit (paper 10)
    :param batch_size: windows per gradient step
    :param learning_rate: AMSGrad learning rate, constant or schedule of the remaining progress
    :param buffer_size: transitions kept in D; the oldest episodes are dropped beyond it
    :param validation_fraction: fraction of episodes held out to measure the validation loss
    :param early_stopping_patience: end a fit after this many epochs without improvement of the held-out loss and
        keep its best epoch (None: always ``n_epochs``)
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
    :param predict_delta: predict s_{t+R} - s_t (the paper predicts the raw state s_{t+R})
    :param policy_kwargs: ``net_arch`` (default ``[256, 256, 256]``; paper nine layers of 1000), ``activation_fn``
        (default SELU, as the paper), ``optimizer_class``, ``optimizer_kwargs``; ``predictor_kwargs`` and
        ``planner_kwargs`` go to the predictor's and planner's constructors on top of the settings above
        (``predictor_kwargs=dict(n_threads=2)`` for the simulator's rollout threads)
    :param stats_window_size: episodes averaged for ``rollout/ep_rew_mean``
    :param tensorboard_log: TensorBoard log folder (None: no TensorBoard)
    :param verbose: 0 silent, 1 training summaries
    :param seed: seed of the random generators
    :param device: torch device of the predictor and planner (``"auto"``: GPU if available)
    """

    policy_aliases: ClassVar[dict[str, type[PCPMPCPolicy]]] = {"MlpPolicy": MlpPolicy}

    def __init__(
        self,
        policy: str | type[PCPMPCPolicy] | GymEnv = "MlpPolicy",
        env: GymEnv | str | None = None,
        plan_range: int = 5,
        horizon: int = 30,
        n_candidates: int = 50,
        n_elites: int = 5,
        cem_iterations: int = 3,
        candidate_std: float = 0.2,
        objective: str = "reward",
        x_index: int | None = None,
        predictor: str | type[Predictor] = "pcp",
        planner: str | type[Planner] = "cem",
        planning_action_noise: float = 0.0,
        episodes_per_iteration: int = 4,
        n_random_episodes: int = 5,
        n_epochs: int = 10,
        batch_size: int = 256,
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
        # the paper's names, handed on in _predictor_kwargs / _planner_kwargs; the predictor and the planner check them
        self.plan_range = plan_range
        self.horizon = horizon
        self.n_candidates = n_candidates
        self.n_elites = n_elites
        self.cem_iterations = cem_iterations
        self.candidate_std = candidate_std
        self.predict_delta = predict_delta
        super().__init__(
            policy,
            env,
            predictor=predictor,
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
        if not self.predictor_class.learns:
            return {}
        return {"plan_range": self.plan_range, "horizon": self.horizon, "predict_delta": self.predict_delta}
