import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.buffers import TrajectoryBuffer
from tests.conftest import TINY, WalkToTheEdge


def episode(length: int, start: float = 0.0):
    states = start + np.arange(length + 1, dtype=np.float32)[:, None]
    return states, np.zeros((length, 1), np.float32), np.ones(length, np.float32)


def test_terminated_episodes_give_windows_cut_at_their_end():
    buffer = TrajectoryBuffer(1, 1, validation_fraction=0.0)
    buffer.add_episode(*episode(3), terminated=True)  # shorter than R=5
    assert buffer.n_windows(5) == 3 and buffer.n_windows(5, include_terminal=False) == 0
    samples = buffer.sample_windows(200, 5, [5], np.random.default_rng(0))
    # every window ends at the terminal state s_3, and is marked terminated
    np.testing.assert_array_equal(samples.n_steps, 3 - samples.states[:, 0])
    np.testing.assert_array_equal(samples.next_states[:, 0], 3.0)
    np.testing.assert_array_equal(samples.reward_sums, samples.n_steps)
    assert (samples.terminations == 1.0).all()
    assert set(samples.states[:, 0]) == {0.0, 1.0, 2.0}


def test_truncated_episodes_give_whole_windows_only():
    buffer = TrajectoryBuffer(1, 1, validation_fraction=0.0)
    buffer.add_episode(*episode(3))
    assert buffer.n_windows(5) == 0 and not buffer.has_terminations
    buffer.add_episode(*episode(8, start=100.0), terminated=True)
    samples = buffer.sample_windows(500, 5, [5], np.random.default_rng(0))
    whole = samples.n_steps == 5
    assert whole.any() and (~whole).any()
    # a whole window that ends at the terminal state is terminated too, the others are not
    ends_at_terminal = samples.next_states[:, 0] == 108.0
    np.testing.assert_array_equal(samples.terminations == 1.0, ends_at_terminal)
    assert (samples.states[:, 0] >= 100.0).all()  # the short truncated episode has no window of 5


def test_env_whose_episodes_end_within_a_few_steps_trains_and_plans():
    # InvertedPendulum's random episodes end after a handful of steps, far fewer than R = 50
    model = PCPMPC("InvertedPendulum-v5", seed=0, **{**TINY, "plan_range": 50, "horizon": 60})
    model.learn(total_timesteps=300)
    assert model.replay_buffer.has_terminations and model.predictor.learns_termination
    assert max(len(actions) for _, actions, _ in model.replay_buffer.episodes) < 50
    assert np.isfinite(model.validation_errors()["val_loss"])
    actions, _ = model.predict(model.get_env().reset(), deterministic=True)
    assert actions.shape == (1, 1)


def test_learned_model_scores_a_plan_that_terminates_early_below_one_that_does_not():
    env = gym.wrappers.TimeLimit(WalkToTheEdge(), max_episode_steps=60)
    model = PCPMPC(
        env, seed=0, **{**TINY, "horizon": 30, "n_epochs": 20, "n_random_episodes": 30, "episodes_per_iteration": 10}
    )
    model.learn(total_timesteps=1500)
    assert model.predictor.learns_termination
    observation = th.zeros(1, 1)
    stay = th.zeros(1, 1, 30, 1)
    to_the_edge = th.ones(1, 1, 30, 1)  # |x| > 1 after 11 steps
    scores = model.policy.score(observation, th.cat([stay, to_the_edge], dim=1))[0]
    assert scores[0] > 25 and scores[1] < 20, scores


def test_ground_truth_stops_counting_at_termination():
    model = PCPMPC(
        "InvertedPendulum-v5", predictor="mujoco", horizon=30, policy_kwargs=dict(predictor_kwargs=dict(n_threads=1))
    )
    model.get_env().seed(0)
    observation = th.as_tensor(model.get_env().reset(), dtype=th.float64)
    # full force one way from the same start: the pole falls, and the env pays 1 per step until then
    env = gym.make("InvertedPendulum-v5")
    env.reset(seed=0)
    steps_alive = 0
    for _ in range(30):
        _, reward, terminated, _, _ = env.step(env.action_space.high)
        steps_alive += reward
        if terminated:
            break
    assert terminated and steps_alive < 30
    push = th.ones(1, 1, 30, 1)
    _, elites = model.predict(observation.numpy(), deterministic=True)
    scores = model.policy.score(observation, th.cat([push, th.as_tensor(elites[:, :1])], dim=1))[0]
    assert scores[0].item() == pytest.approx(steps_alive)
    assert scores[1] > scores[0]
