"""Evaluation helpers shared by the main job and the benchmarks (SB3's ``evaluate_policy`` underneath)."""

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv


class UniformRandomPolicy:
    """The random policy baseline, with the ``predict`` signature that ``evaluate_policy`` expects."""

    def __init__(self, action_space: spaces.Box, seed: int | None = None):
        self.action_space = action_space
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: np.ndarray, state=None, episode_start=None, deterministic: bool = False):
        n_envs = len(observation)
        actions = self.rng.uniform(self.action_space.low, self.action_space.high, (n_envs, *self.action_space.shape))
        return actions.astype(self.action_space.dtype), None


def evaluate(model, env: VecEnv, n_eval_episodes: int) -> tuple[float, float]:
    """Deterministic evaluation, ``(mean, std)`` of the episode return over ``n_eval_episodes``."""
    mean, std = evaluate_policy(model, env, n_eval_episodes=n_eval_episodes, deterministic=True)
    return float(mean), float(std)
