import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

# small models on a shared machine: one torch thread per test process (more threads were measured ~100x slower)
th.set_num_threads(1)


def short_swimmer(max_episode_steps: int = 100) -> gym.Env:
    return gym.make("Swimmer-v5", max_episode_steps=max_episode_steps)


# hyperparameters that keep a PCPMPC small enough for unit tests
TINY = dict(
    plan_range=5,
    horizon=10,
    n_candidates=16,
    n_elites=4,
    episodes_per_iteration=1,
    n_random_episodes=5,
    n_epochs=2,
    batch_size=64,
    policy_kwargs=dict(net_arch=[32, 32]),
)


class NonFiniteAfter(gym.Wrapper):
    """Returns a NaN observation from step ``bad_step`` of the wrapped env on."""

    def __init__(self, env: gym.Env, bad_step: int):
        super().__init__(env)
        self.bad_step, self.steps = bad_step, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps >= self.bad_step:
            obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info


class DiscreteObservationEnv(gym.Env):
    observation_space = spaces.Discrete(4)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        return 0, {}

    def step(self, action):
        return 0, 0.0, False, False, {}


@pytest.fixture
def swimmer():
    return short_swimmer()


class WalkToTheEdge(gym.Env):
    """
    x' = x + 0.1 a, reward 1 per step, terminated once |x| > edge: a plan that walks to an edge loses the rewards
    after it, one that stays near 0 keeps them all. Episodes of the random policy end within a few dozen steps.
    """

    def __init__(self, edge: float = 1.0):
        self.edge = edge

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.float32(self.np_random.uniform(-0.5, 0.5))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x = np.float32(self.x + 0.1 * float(np.clip(action[0], -1, 1)))
        return np.array([self.x], np.float32), 1.0, bool(abs(self.x) > self.edge), False, {}
