"""
The model study's fixed dataset (paper 3.3): trajectories of a PPO agent, "recording the trajectories that it takes".

PPO is trained by this package's zoo harness (``python -m sb3_mbrl.train --algo ppo``) with checkpoints (policy and
VecNormalize statistics) every ``checkpoint_freq`` env steps; each checkpoint then runs ``episodes_per_checkpoint``
episodes with its stochastic policy, so that the data spans poor to good behaviour. Every episode keeps the
simulator's x position (``qpos[0]``, not in the observation) for the distance-travelled errors. Episodes are split
into training and validation ones by ``TrajectoryBuffer`` (``validation_fraction``).

Distance travelled by a model: where the env's reward is ``w_f * x_velocity - w_c * ||a||^2`` (Swimmer-v5,
HalfCheetah-v5), a model's predicted return over k steps gives its predicted x progress,
``dt / w_f * (return + w_c * sum ||a||^2)``; that this identity holds on the recorded data is checked.
"""

import pickle
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from tqdm.auto import tqdm

from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.files import pickle_atomic
from sb3_mbrl.common.predictors import PlanConditionalPredictor


@dataclass
class PPODataset:
    """Episodes of PPO checkpoints: ``buffer`` (D, split into training and validation episodes) and, per episode in
    the buffer's order, the x positions ``x_positions[e]`` ``(T + 1,)`` and the checkpoint's env steps."""

    env_id: str
    buffer: TrajectoryBuffer
    x_positions: list[np.ndarray]
    checkpoint_steps: list[int]
    episode_returns: list[float]

    def save(self, path: Path) -> None:
        """Atomically: an interrupted save leaves the last good dataset."""
        pickle_atomic(path, self)

    @staticmethod
    def load(path: Path) -> "PPODataset":
        with open(path, "rb") as file:
            return pickle.load(file)


class XProgress:
    """x progress from a predicted return: ``dt / w_f * (return + w_c * sum ||a||^2)`` for the env's reward."""

    def __init__(self, env_id: str):
        env = gym.make(env_id).unwrapped
        names = ("_forward_reward_weight", "_ctrl_cost_weight")
        if not all(hasattr(env, name) for name in names) or hasattr(env, "_healthy_reward"):
            raise ValueError(
                f"--env {env_id}: the distance travelled is read off the predicted return only where the reward is "
                "forward_reward_weight * x_velocity - ctrl_cost_weight * ||a||^2 (Swimmer-v5, HalfCheetah-v5)"
            )
        self.dt, self.forward_weight, self.ctrl_weight = env.dt, env._forward_reward_weight, env._ctrl_cost_weight

    def __call__(self, returns: np.ndarray | th.Tensor, actions: np.ndarray | th.Tensor):
        """
        :param returns: sums of rewards over k steps, ``(...)``
        :param actions: the k actions, ``(..., k, act_dim)``
        :return: x_{t+k} - x_t, ``(...)``
        """
        return self.from_control(returns, (actions**2).sum(axis=(-2, -1)))

    def from_control(self, returns, control):
        """The same from the summed squared actions ``control`` = sum ||a||^2 over the k steps, ``(...)``."""
        return self.dt / self.forward_weight * (returns + self.ctrl_weight * control)


def train_ppo(folder: Path, env_id: str, n_timesteps: int, checkpoint_freq: int, seed: int) -> Path:
    """PPO through the zoo harness with checkpoints (skipped when its final model is there); the checkpoint folder."""
    checkpoints = folder / "checkpoints"
    if (folder / "ppo" / f"{env_id}_1" / f"{env_id}.zip").exists():
        return checkpoints
    import yaml

    from sb3_mbrl.zoo import hyperparams_dir

    entry = yaml.safe_load((hyperparams_dir() / "ppo.yml").read_text()).get(env_id, {})
    n_envs = entry.get("n_envs", 1)  # the checkpoint callback counts calls of n_envs steps
    callback = (
        "[{'stable_baselines3.common.callbacks.CheckpointCallback': "
        f"dict(save_freq={max(checkpoint_freq // n_envs, 1)}, save_path='{checkpoints}', save_vecnormalize=True)}}]"
    )
    command = [sys.executable, "-m", "sb3_mbrl.train", "--algo", "ppo", "--env", env_id, "--seed", str(seed)]
    command += ["-n", str(n_timesteps), "-f", str(folder), "--num-threads", "1", "--eval-freq", str(n_timesteps)]
    command += ["-params", f"callback:{callback}"]
    print(" ".join(command[1:]), flush=True)
    subprocess.run(command, check=True)
    return checkpoints


def collect(
    checkpoints: Path, env_id: str, episodes_per_checkpoint: int, validation_fraction: float, seed: int
) -> PPODataset:
    """Episodes of every checkpoint's stochastic policy (in order of training), with x from the simulator."""
    from stable_baselines3 import PPO

    paths = sorted(checkpoints.glob("rl_model_*_steps.zip"), key=lambda path: int(path.stem.split("_")[-2]))
    if not paths:
        raise FileNotFoundError(f"no PPO checkpoint under {checkpoints}")
    env = gym.make(env_id)
    buffer = TrajectoryBuffer(
        *env.observation_space.shape, *env.action_space.shape, validation_fraction=validation_fraction
    )
    dataset = PPODataset(env_id, buffer, [], [], [])
    x_progress = XProgress(env_id)
    low, high = env.action_space.low, env.action_space.high
    if not (np.all(low == -1.0) and np.all(high == 1.0)):
        raise ValueError(f"{env_id}: the dataset keeps actions as taken, which needs the action space [-1, 1]")
    episode_seed = seed
    for path in tqdm(paths, desc="PPO checkpoints"):
        steps = int(path.stem.split("_")[-2])
        model = PPO.load(path, device="cpu")
        with open(checkpoints / f"rl_model_vecnormalize_{steps}_steps.pkl", "rb") as file:
            normalization = pickle.load(file)
        for _ in range(episodes_per_checkpoint):
            observation, _ = env.reset(seed=episode_seed)
            episode_seed += 1
            states, actions, rewards, xs = [observation], [], [], [env.unwrapped.data.qpos[0]]
            done = False
            while not done:
                action, _ = model.predict(normalization.normalize_obs(observation), deterministic=False)
                action = np.clip(action, low, high)
                observation, reward, terminated, truncated, _ = env.step(action)
                states.append(observation), actions.append(action), rewards.append(reward)
                xs.append(env.unwrapped.data.qpos[0])
                done = terminated or truncated
            xs = np.array(xs)
            # the identity the distance-travelled errors rest on, on every step of the data
            from_rewards = x_progress(np.array(rewards), np.array(actions)[:, None])
            if not np.allclose(from_rewards, np.diff(xs), atol=1e-6):
                raise RuntimeError(f"{env_id}: x progress from the rewards does not match the simulator's x")
            buffer.add_episode(np.array(states), np.array(actions), np.array(rewards), terminated=terminated)
            dataset.x_positions.append(xs)
            dataset.checkpoint_steps.append(steps)
            dataset.episode_returns.append(float(np.sum(rewards)))
    return dataset


def load_or_build(
    folder: Path,
    env_id: str,
    ppo_timesteps: int = 300_000,
    checkpoint_freq: int = 25_000,
    episodes_per_checkpoint: int = 5,
    validation_fraction: float = 0.2,
    seed: int = 0,
) -> PPODataset:
    """``folder/dataset.pkl``, built (PPO trained, checkpoints run) when it is not there."""
    path = folder / "dataset.pkl"
    if path.exists():
        return PPODataset.load(path)
    checkpoints = train_ppo(folder / "ppo", env_id, ppo_timesteps, checkpoint_freq, seed)
    dataset = collect(checkpoints, env_id, episodes_per_checkpoint, validation_fraction, seed)
    dataset.save(path)
    return dataset


def validation_windows(
    dataset: PPODataset, length: int, n_windows: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Windows of ``length`` steps of the validation episodes, starts drawn uniformly.

    :return: states ``(n_windows, length + 1, obs_dim)``, actions ``(n_windows, length, act_dim)`` and x positions
        ``(n_windows, length + 1)``
    """
    buffer = dataset.buffer
    chosen = [i for i, held_out in enumerate(buffer.is_validation) if held_out and len(buffer.episodes[i][1]) >= length]
    if not chosen:
        raise ValueError(f"no validation episode has {length} steps")
    episodes = rng.choice(chosen, size=n_windows)
    states, actions, xs = [], [], []
    for episode in episodes:
        episode_states, episode_actions, _ = buffer.episodes[episode]
        start = rng.integers(len(episode_actions) - length + 1)
        states.append(episode_states[start : start + length + 1])
        actions.append(episode_actions[start : start + length])
        xs.append(dataset.x_positions[episode][start : start + length + 1])
    return np.stack(states), np.stack(actions), np.stack(xs)


@th.no_grad()
def predict_every_step(predictor: PlanConditionalPredictor, states: th.Tensor, plans: th.Tensor):
    """
    F_k(s_t, a_t..a_{t+k-1}) for every k = 1..K: floor(k / R) applications of f_R, then one of R' = k mod R.

    :param states: ``(batch, obs_dim)``
    :param plans: ``(batch, K, act_dim)``
    :return: predicted states ``(batch, K, obs_dim)`` and returns ``(batch, K)``
    """
    batch, n_steps, _ = plans.shape
    plan_range = predictor.plan_range
    # s~ and the return after each whole application, j = 0..floor(K / R)
    whole_states, whole_returns = [states], [states.new_zeros(batch)]
    for start in range(0, n_steps - plan_range + 1, plan_range):
        next_states, rewards, _ = predictor(whole_states[-1], plans[:, start : start + plan_range])
        whole_states.append(next_states)
        whole_returns.append(whole_returns[-1] + rewards)
    predicted_states = states.new_empty(batch, n_steps, states.shape[1])
    predicted_returns = states.new_empty(batch, n_steps)
    for k in range(1, n_steps + 1):
        whole, rest = divmod(k, plan_range)
        if rest == 0:
            predicted_states[:, k - 1], predicted_returns[:, k - 1] = whole_states[whole], whole_returns[whole]
    # every partial chunk in one batch: (k with k mod R != 0) x batch rows
    partial = [k for k in range(1, n_steps + 1) if k % plan_range]
    if partial:
        starts = [(k // plan_range) * plan_range for k in partial]
        chunk_states = th.cat([whole_states[k // plan_range] for k in partial])
        chunk_plans = th.zeros(len(partial) * batch, plan_range, plans.shape[2], dtype=plans.dtype, device=plans.device)
        lengths = []
        for index, (k, start) in enumerate(zip(partial, starts)):
            chunk_plans[index * batch : (index + 1) * batch, : k - start] = plans[:, start:k]
            lengths.append(th.full((batch,), k - start, device=plans.device))
        next_states, rewards, _ = predictor(chunk_states, chunk_plans, th.cat(lengths))
        for index, k in enumerate(partial):
            rows = slice(index * batch, (index + 1) * batch)
            predicted_states[:, k - 1] = next_states[rows]
            predicted_returns[:, k - 1] = whole_returns[k // plan_range] + rewards[rows]
    return predicted_states, predicted_returns
