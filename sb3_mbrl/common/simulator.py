"""The ground-truth model MJC(s_t, a_t..a_{t+H-1}) of a Gymnasium MuJoCo env (paper 3.2, Appendix A).

The planner needs the simulator's state, which an observation does not hold (the x position, the constraint solver's
warm start, the time). ``PhysicsStateObservation`` appends it to the observation, so that it reaches the policy
through SB3's ``predict(observation, ...)`` whatever the VecEnv (dummy or subprocess), in ``evaluate_policy`` and in
the zoo's ``enjoy`` alike; ``MujocoSimulator`` rolls plans out from it.
"""

import os
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
import torch as th
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from mujoco import rollout as mj_rollout
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.vec_env import VecEnv

from sb3_mbrl.common.checks import check_float
from sb3_mbrl.common.predictors import Predictor, Rollout, scale_action

# what mj_getState/mj_setState read and write: time, qpos, qvel, act, history, mocap, userdata, plugins
PHYSICS_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def physics_state_size(model: mujoco.MjModel) -> int:
    """Length of the state ``get_physics_state`` returns."""
    return mujoco.mj_stateSize(model, PHYSICS_STATE) + model.nv + 6 * model.nbody


def get_physics_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """
    The simulator's state as one vector ``(physics_state_size,)``: the full physics state, qacc_warmstart (the
    constraint solver's start) and the body positions xpos, xipos as the last physics step left them (v5 envs read
    these before stepping: Ant, Humanoid, Pusher, Reacher).
    """
    state = np.empty(mujoco.mj_stateSize(model, PHYSICS_STATE))
    mujoco.mj_getState(model, data, state, PHYSICS_STATE)
    return np.concatenate([state, data.qacc_warmstart, data.xpos.ravel(), data.xipos.ravel()])


def set_physics_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Inverse of ``get_physics_state``."""
    n_physics, nv, nbody = mujoco.mj_stateSize(model, PHYSICS_STATE), model.nv, model.nbody
    mujoco.mj_setState(model, data, np.ascontiguousarray(state[:n_physics]), PHYSICS_STATE)
    data.qacc_warmstart[:] = state[n_physics : n_physics + nv]
    positions = state[n_physics + nv :].reshape(2, nbody, 3)
    data.xpos[:], data.xipos[:] = positions[0], positions[1]


def mujoco_env(env: gym.Env, parameter: str = "env") -> MujocoEnv:
    """The ``MujocoEnv`` under ``env``'s wrappers, or a ValueError that says what is needed."""
    unwrapped = env.unwrapped
    if not isinstance(unwrapped, MujocoEnv):
        name = env.spec.id if env.spec is not None else type(unwrapped).__name__
        raise ValueError(
            f"{parameter}: predictor='mujoco' plans with the MuJoCo simulator and needs a Gymnasium MuJoCo env "
            f"(gymnasium.envs.mujoco.MujocoEnv, e.g. 'Swimmer-v5'), got {name}"
        )
    return unwrapped


class PhysicsStateObservation(gym.ObservationWrapper):
    """
    Observation ``[env observation, physics state]``: what the ground-truth planner needs to roll plans out from the
    env's exact state. The physics state is ``get_physics_state`` (float64); ``simulator_env`` says how to build the
    same simulator again (env id and keyword arguments), which is what the policy saves.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._mujoco = mujoco_env(env)
        if self._mujoco.spec is None:
            raise ValueError("env: predictor='mujoco' needs an env made by gymnasium.make, to rebuild its simulator")
        self.simulator_env = {"id": self._mujoco.spec.id, "kwargs": dict(self._mujoco.spec.kwargs)}
        size = physics_state_size(self._mujoco.model)
        inner = env.observation_space
        self.observation_space = gym.spaces.Box(
            low=np.concatenate([inner.low.astype(np.float64), np.full(size, -np.inf)]),
            high=np.concatenate([inner.high.astype(np.float64), np.full(size, np.inf)]),
            dtype=np.float64,
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.concatenate([observation, get_physics_state(self._mujoco.model, self._mujoco.data)])


# Rewards and terminations computed from rollout states, vectorised over (plans, steps). Each takes the env (for its
# weights), qpos before and after each env step (batch, horizon, nq), qvel after (batch, horizon, nv) and the actions
# as passed to env.step (batch, horizon, act_dim), and returns rewards and terminations (batch, horizon).
StateReward = Callable[[MujocoEnv, np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


# envs whose root has a hinge about y (pitch) at qpos[ROOT_PITCH_QPOS]: past pi/2 the body has turned over
PITCH_ROOT_ENVS = ("HalfCheetahEnv", "HopperEnv", "Walker2dEnv")
ROOT_PITCH_QPOS = 2


# MuJoCo's warnings for a NaN, Inf or huge qpos / qvel / qacc: it then resets the simulation to its initial state
UNSTABLE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


def unstable_warnings(data: mujoco.MjData) -> int:
    """How many times MuJoCo found the simulation of ``data`` unstable since its last reset."""
    return sum(int(data.warning[warning].number) for warning in UNSTABLE_WARNINGS)


class SimulationStability(gym.Wrapper):
    """
    Adds ``info["simulation_unstable"]`` to every step: whether MuJoCo found the simulation unstable during it (a
    NaN, Inf or huge qpos, qvel or qacc, after which it resets the simulation, so that the step's reward, and a
    return that counts it, mean nothing; the paper's Appendix A: "CEM is able to break the simulation").
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._data = mujoco_env(env).data

    def step(self, action):
        before = unstable_warnings(self._data)
        observation, reward, terminated, truncated, info = self.env.step(action)
        info["simulation_unstable"] = unstable_warnings(self._data) > before
        return observation, reward, terminated, truncated, info


def _forward_minus_control(env, qpos_before, qpos_after, actions) -> np.ndarray:
    # forward_reward_weight * dx/dt - ctrl_cost_weight * |a|^2, as Swimmer/HalfCheetah/Hopper/Walker2d-v5 step()
    x_velocity = (qpos_after[..., 0] - qpos_before[..., 0]) / env.dt
    control_cost = env._ctrl_cost_weight * np.sum(np.square(actions), axis=-1)
    return env._forward_reward_weight * x_velocity - control_cost


def _no_termination(env, qpos_before, qpos_after, qvel_after, actions):
    return _forward_minus_control(env, qpos_before, qpos_after, actions), np.zeros(qpos_after.shape[:2], dtype=bool)


def _healthy_walker(env, qpos_before, qpos_after, qvel_after, actions):
    # Hopper/Walker2d-v5: z and pitch in range (Hopper: and every other state in range too)
    z, angle = qpos_after[..., 1], qpos_after[..., 2]
    healthy = (env._healthy_z_range[0] < z) & (z < env._healthy_z_range[1])
    healthy &= (env._healthy_angle_range[0] < angle) & (angle < env._healthy_angle_range[1])
    if hasattr(env, "_healthy_state_range"):
        state = np.concatenate([qpos_after, qvel_after], axis=-1)[..., 2:]
        low, high = env._healthy_state_range
        healthy &= np.all((low < state) & (state < high), axis=-1)
    reward = _forward_minus_control(env, qpos_before, qpos_after, actions) + healthy * env._healthy_reward
    return reward, ~healthy & env._terminate_when_unhealthy


def _upright_pendulum(env, qpos_before, qpos_after, qvel_after, actions):
    # InvertedPendulum-v5: 1 per step while |angle| <= 0.2 and the observation (qpos, qvel) is finite
    finite = np.isfinite(qpos_after).all(axis=-1) & np.isfinite(qvel_after).all(axis=-1)
    terminated = ~finite | (np.abs(qpos_after[..., 1]) > 0.2)
    return (~terminated).astype(np.float64), terminated


STATE_REWARDS: dict[str, StateReward] = {
    "SwimmerEnv": _no_termination,
    "HalfCheetahEnv": _no_termination,
    "HopperEnv": _healthy_walker,
    "Walker2dEnv": _healthy_walker,
    "InvertedPendulumEnv": _upright_pendulum,
}


class MujocoSimulator:
    """
    MJC(s_t, a_t..a_{t+H-1}): exact rollouts of a Gymnasium MuJoCo env from its physics state.

    Envs in ``STATE_REWARDS`` (Swimmer, HalfCheetah, Hopper, Walker2d, InvertedPendulum) take the fast path: all
    plans in one ``mujoco.rollout`` call on a persistent thread pool (one ``MjData`` per thread, each action held for
    ``frame_skip`` physics steps), with reward and termination computed from the rollout states in numpy. The others
    (Ant, Humanoid, HumanoidStandup, InvertedDoublePendulum, Pusher, Reacher) reward quantities that are not in the
    state (contact forces, body positions of the previous physics step); they take the exact slow path, which replays
    each plan with the env's own ``step`` on a private copy of the env.

    :param env_id: Gymnasium id of the env
    :param env_kwargs: keyword arguments it was made with
    :param n_threads: rollout threads (None: every core this process may use)
    :param replay: force the slow path (``env.step`` replay), for checks and speed comparisons
    :param flip_penalty: subtracted from ``rollout``'s return for every step with the root pitch (qpos[2]) beyond
        pi/2, i.e. turned over (HalfCheetah, Hopper, Walker2d only); 0: the env's reward alone
    """

    def __init__(
        self,
        env_id: str,
        env_kwargs: dict[str, Any] | None = None,
        n_threads: int | None = None,
        replay: bool = False,
        flip_penalty: float = 0.0,
    ):
        self.env = mujoco_env(gym.make(env_id, **(env_kwargs or {})), "env")
        self.flip_penalty = check_float("flip_penalty", flip_penalty)
        if self.flip_penalty and type(self.env).__name__ not in PITCH_ROOT_ENVS:
            raise ValueError(
                f"flip_penalty needs an env whose qpos[2] is the root's pitch ({', '.join(PITCH_ROOT_ENVS)}), "
                f"got {env_id}"
            )
        self.model = self.env.model
        self.frame_skip = int(self.env.frame_skip)
        self.state_size = physics_state_size(self.model)
        self.n_physics = mujoco.mj_stateSize(self.model, PHYSICS_STATE)
        self.state_reward = None if replay else STATE_REWARDS.get(type(self.env).__name__)
        self.fast = self.state_reward is not None
        self.n_threads = n_threads or len(os.sched_getaffinity(0))
        self._pool = mj_rollout.Rollout(nthread=self.n_threads) if self.fast else None
        self._thread_data = [mujoco.MjData(self.model) for _ in range(self.n_threads)] if self.fast else None

    def close(self) -> None:
        """Stop the rollout threads."""
        if getattr(self, "_pool", None) is not None:  # not there when __init__ failed
            self._pool.close()
            self._pool = None

    def __del__(self):
        self.close()

    def simulate(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Roll each plan out from its state.

        :param states: physics states ``(batch, state_size)`` (``get_physics_state``)
        :param actions: env actions ``(batch, horizon, act_dim)``, as they would be passed to ``env.step``
        :return: full physics states (``mjSTATE_FULLPHYSICS``) after each env step ``(batch, horizon, n_physics)``, the env's rewards
            ``(batch, horizon)`` and terminations ``(batch, horizon)``; after the first termination the rewards are 0
            and the terminations True on the slow path, whatever the simulator continues to on the fast path
        """
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != self.state_size:
            raise ValueError(f"states must be (batch, {self.state_size}) physics states, got {states.shape}")
        if actions.ndim != 3 or actions.shape[0] != states.shape[0] or actions.shape[2] != self.model.nu:
            raise ValueError(
                f"actions must be (batch={states.shape[0]}, horizon, {self.model.nu}), got {actions.shape}"
            )
        if self.fast:
            return self._simulate_rollout(states, actions)
        return self._simulate_replay(states, actions)

    def rollout(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        The final physics state of each plan (at its first termination on the slow path) and its return, the env's
        reward summed up to and including the first termination.

        :return: ``(batch, n_physics)`` and ``(batch,)``
        """
        physics, rewards, terminated = self.simulate(states, actions)
        if self.flip_penalty:
            rewards = rewards - self.flip_penalty * (np.abs(physics[..., 1 + ROOT_PITCH_QPOS]) > np.pi / 2)
        last_step = np.isfinite(physics[:, :, 1]).sum(axis=1) - 1  # the slow path stops at a termination
        # a step counts while no earlier step has terminated
        alive = np.concatenate([np.ones_like(terminated[:, :1]), ~terminated[:, :-1]], axis=1).cumprod(axis=1)
        return physics[np.arange(len(physics)), last_step], np.where(alive.astype(bool), rewards, 0.0).sum(axis=1)

    def _simulate_rollout(self, states, actions):
        # each action is held for frame_skip physics steps, as MujocoEnv.do_simulation
        control = np.repeat(actions.astype(np.float64), self.frame_skip, axis=1)
        substeps, _ = self._pool.rollout(
            self.model,
            self._thread_data,
            states[:, : self.n_physics],
            control,
            initial_warmstart=states[:, self.n_physics : self.n_physics + self.model.nv],
        )
        physics = substeps[:, self.frame_skip - 1 :: self.frame_skip]
        nq, nv = self.model.nq, self.model.nv
        qpos_after, qvel_after = physics[..., 1 : 1 + nq], physics[..., 1 + nq : 1 + nq + nv]
        qpos_before = np.concatenate([states[:, None, 1 : 1 + nq], qpos_after[:, :-1]], axis=1)
        rewards, terminated = self.state_reward(self.env, qpos_before, qpos_after, qvel_after, actions)
        return physics, rewards, terminated

    def _simulate_replay(self, states, actions):
        batch, horizon = actions.shape[:2]
        physics = np.full((batch, horizon, self.n_physics), np.nan)
        rewards = np.zeros((batch, horizon))
        terminated = np.ones((batch, horizon), dtype=bool)
        model, data = self.model, self.env.data
        for plan in range(batch):
            set_physics_state(model, data, states[plan])
            for step in range(horizon):
                _, rewards[plan, step], terminated[plan, step], _, _ = self.env.step(actions[plan, step])
                mujoco.mj_getState(model, data, physics[plan, step], PHYSICS_STATE)
                if terminated[plan, step]:
                    break
        return physics, rewards, terminated


class MujocoPredictor(Predictor):
    """
    The simulator as a predictor that does not learn: MJC(s_t, a_t..a_{t+H-1}) (paper 3.2), batched over plans.
    It rolls out from the physics state at the end of each observation (``PhysicsStateObservation``), in float64;
    its states are full physics states (time, qpos, ...), so x is qpos[0], index 1.

    :param obs_dim: size of an observation (the env's observation, then the physics state)
    :param act_dim: size of an action
    :param simulator_env: ``{"id": env id, "kwargs": make kwargs}`` of the simulated env
    :param n_threads: rollout threads (None: every core this process may use)
    :param flip_penalty: planning only: subtracted per step turned over (``MujocoSimulator``); 0: the env's reward
    """

    learns: ClassVar[bool] = False
    own_x_index: ClassVar[int | None] = 1
    observation_dtype: ClassVar[th.dtype] = th.float64

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        simulator_env: dict[str, Any] | None = None,
        n_threads: int | None = None,
        flip_penalty: float = 0.0,
    ):
        super().__init__()
        if simulator_env is None:
            raise ValueError("predictor='mujoco' needs simulator_env, the id and kwargs of the simulated env")
        self.simulator_env = simulator_env
        self.simulator = MujocoSimulator(
            simulator_env["id"], simulator_env["kwargs"], n_threads, flip_penalty=flip_penalty
        )
        space = self.simulator.env.action_space
        self.register_buffer("action_low", th.as_tensor(space.low, dtype=th.float32).reshape(-1))
        self.register_buffer("action_high", th.as_tensor(space.high, dtype=th.float32).reshape(-1))

    @classmethod
    def prepare_env(cls, env: Any) -> Any:
        if isinstance(env, VecEnv):
            if not all(env.env_is_wrapped(PhysicsStateObservation)):
                raise ValueError(
                    "env: predictor='mujoco' reads the simulator's state from the observation; build the VecEnv with "
                    "make_vec_env(env_id, wrapper_class=sb3_mbrl.common.simulator.PhysicsStateObservation)"
                )
            return env
        return env if is_wrapped(env, PhysicsStateObservation) else PhysicsStateObservation(env)

    @classmethod
    def kwargs_from_env(cls, env: Any) -> dict[str, Any]:
        return {"simulator_env": env.get_attr("simulator_env")[0]}

    def planning_states(self, observations: th.Tensor) -> th.Tensor:
        return observations[:, -self.simulator.state_size :]

    def rollout(
        self, states: th.Tensor, plans: th.Tensor, generator: th.Generator | None = None, discount: float = 1.0
    ) -> Rollout:
        """:return: final physics states ``(batch, 1, n_physics)`` and returns ``(batch, 1)``, float64"""
        if discount != 1.0:
            raise ValueError(f"the simulator sums its rewards undiscounted (discount=1), got discount={discount}")
        actions = scale_action(plans, self.action_low, self.action_high).cpu().numpy()
        final, returns = self.simulator.rollout(states.cpu().numpy(), actions)
        return Rollout(
            th.as_tensor(final, device=plans.device)[:, None], th.as_tensor(returns, device=plans.device)[:, None]
        )
