import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.predictors import Predictor, Rollout
from tests.conftest import TINY, WalkToTheEdge, short_swimmer


def test_constructor_forms(swimmer):
    assert PCPMPC("Swimmer-v5").n_envs == 1
    model = PCPMPC("MlpPolicy", swimmer, **TINY)
    assert model.predictor.plan_range == 5 and model.planner.horizon == 10
    vec_model = PCPMPC(make_vec_env(short_swimmer, n_envs=3), **TINY)
    assert vec_model.n_envs == 3


def test_predict_with_two_envs_and_state():
    env = make_vec_env(short_swimmer, n_envs=2, seed=0)
    model = PCPMPC(env, seed=0, **TINY)
    obs = env.reset()
    actions, state = model.predict(obs, deterministic=True)
    assert actions.shape == (2, 2) and state.shape == (2, 4, 10, 2)
    assert np.all(np.abs(actions) <= 1.0)
    again, same_state = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, again)
    np.testing.assert_array_equal(state, same_state)
    # with state: deterministic given (observation, state, episode_start); a reset drops the warm start
    warm, _ = model.predict(obs, state=state, episode_start=np.zeros(2, bool), deterministic=True)
    np.testing.assert_array_equal(
        warm, model.predict(obs, state=state, episode_start=np.zeros(2, bool), deterministic=True)[0]
    )
    reset, _ = model.predict(obs, state=state, episode_start=np.ones(2, bool), deterministic=True)
    np.testing.assert_array_equal(reset, actions)
    with pytest.raises(ValueError, match="state must be the warm-start plans of shape"):
        model.predict(obs, state=state[:1])
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == (2,)


def test_actions_are_mapped_onto_the_action_space():
    env = gym.wrappers.RescaleAction(
        short_swimmer(), min_action=np.array([0.0, -3.0]), max_action=np.array([2.0, -1.0])
    )
    model = PCPMPC(env, seed=0, **TINY)
    actions, _ = model.predict(np.zeros((64, 8)))
    assert (actions[:, 0] >= 0).all() and (actions[:, 0] <= 2).all()
    assert (actions[:, 1] >= -3).all() and (actions[:, 1] <= -1).all()
    # evaluate_policy drives it through the warm-start state
    mean, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=1)
    assert np.isfinite(mean)


def test_short_learn_lowers_validation_loss_and_logs(tmp_path):
    # 10 random episodes (one held out), then fits: 5 were too few for a held-out loss that always fell (seed 0)
    model = PCPMPC(short_swimmer(), seed=0, **{**TINY, "n_epochs": 30, "n_random_episodes": 10})
    model.set_logger(configure(str(tmp_path), ["csv", "tensorboard"]))
    model.learn(total_timesteps=1200)
    assert model.replay_buffer.n_episodes_added >= 11
    fitted = model.validation_errors()["val_loss"]
    for layer in model.policy.predictor.net:
        if isinstance(layer, th.nn.Linear):
            layer.reset_parameters()
    assert fitted < 0.5 * model.validation_errors()["val_loss"]
    progress = pd.read_csv(tmp_path / "progress.csv")
    for key in [
        "train/loss",
        "train/val_loss",
        "train/val_state_error",
        "rollout/ep_rew_mean",
        "rollout/planning_ms_per_step",
        "time/fps",
        "time/planning_s",
        "time/env_s",
        "time/fit_s",
        "train/dataset_mb",
    ]:
        assert progress[key].notna().all(), key
    assert "time/value_s" not in progress  # no terminal value
    # where the wall-clock went: cumulative, positive, together within the learn's elapsed time
    parts = progress[["time/planning_s", "time/env_s", "time/fit_s"]]
    assert (parts.diff().dropna() >= 0).all().all() and (parts.iloc[-1] > 0).all()
    assert parts.iloc[-1].sum() <= progress["time/time_elapsed"].iloc[-1] + 1
    # D's memory: at least its float32 states, actions and rewards
    buffer = model.replay_buffer
    floats = buffer.n_transitions * (buffer.obs_dim + buffer.act_dim + 1) + len(buffer) * buffer.obs_dim
    assert buffer.nbytes >= 4 * floats and progress["train/dataset_mb"].iloc[-1] > 0
    assert list(tmp_path.glob("events.out.tfevents*"))


def test_callback_stops_training():
    class StopAt(BaseCallback):
        def __init__(self, n_calls: int):
            super().__init__()
            self.limit = n_calls

        def _on_step(self) -> bool:
            return self.n_calls < self.limit

    env = make_vec_env(short_swimmer, n_envs=2)
    model = PCPMPC(env, **TINY)
    callback = StopAt(n_calls=30)
    model.learn(total_timesteps=10_000, callback=callback)
    assert callback.n_calls == 30 and model.num_timesteps == 60  # once per VecEnv step, n_envs steps each
    # the steps taken so far are kept as (truncated) episodes
    assert model.replay_buffer.n_transitions == 60


def test_save_load_reproduces_actions_exactly(tmp_path):
    env = make_vec_env(short_swimmer, n_envs=2, seed=1)
    model = PCPMPC(env, seed=1, **TINY)
    model.learn(total_timesteps=1200)
    obs = env.reset()
    actions, state = model.predict(obs, deterministic=True)
    next_actions, _ = model.predict(obs + 0.1, state=state, episode_start=np.array([False, True]), deterministic=True)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "dataset")
    loaded = PCPMPC.load(tmp_path / "model.zip")  # no env needed
    loaded_actions, loaded_state = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, loaded_actions)
    np.testing.assert_array_equal(state, loaded_state)
    loaded_next, _ = loaded.predict(obs + 0.1, state=state, episode_start=np.array([False, True]), deterministic=True)
    np.testing.assert_array_equal(next_actions, loaded_next)
    # the dataset comes back and training resumes from it, without new random episodes
    resumed = PCPMPC.load(tmp_path / "model.zip", env=env)
    resumed.load_replay_buffer(tmp_path / "dataset.pkl")
    assert resumed.replay_buffer.n_transitions == model.replay_buffer.n_transitions
    before = resumed.replay_buffer.n_episodes_added
    resumed.learn(total_timesteps=200, reset_num_timesteps=False)
    assert resumed.num_timesteps == model.num_timesteps + 200
    assert resumed.replay_buffer.n_episodes_added > before


class ExactWalkPredictor(Predictor):
    """The exact model of ``WalkToTheEdge`` without its edge, as two particles 0.01 either side of the truth."""

    learns = False
    own_x_index = 0

    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()

    def rollout(self, states, plans, generator=None):
        final = states + 0.1 * plans.sum(dim=1)  # (batch, 1)
        particles = final[:, None] + th.tensor([-0.01, 0.01])[None, :, None]
        return Rollout(particles, th.ones(len(states), 2) * plans.shape[1])


def test_a_predictor_class_plugs_in_without_a_registry_entry():
    env = gym.wrappers.TimeLimit(WalkToTheEdge(edge=100.0), max_episode_steps=20)
    model = PCPMPC(env, predictor=ExactWalkPredictor, objective="x_progress", seed=0, **{**TINY, "horizon": 5})
    assert isinstance(model.predictor, ExactWalkPredictor) and model.predictor_class is ExactWalkPredictor
    observation = th.zeros(1, 1)
    plans = th.stack([th.full((5, 1), 1.0), th.full((5, 1), -1.0)])[None]
    # the objective averages the particles: x travelled, +0.5 and -0.5
    np.testing.assert_allclose(model.policy.score(observation, plans).numpy(), [[0.5, -0.5]], atol=1e-6)
    actions, _ = model.predict(np.zeros((1, 1)), deterministic=True)
    assert actions[0, 0] > 0.5  # walks right, where x grows
    model.learn(total_timesteps=40)  # nothing to fit: planner episodes only
    assert model.replay_buffer.n_transitions == 40
