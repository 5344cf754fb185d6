import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces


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
