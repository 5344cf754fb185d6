"""The RNN predictor: the ACP's network trained by backpropagation through time, with a curriculum and clipping."""

import numpy as np
import pytest
import torch as th

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.predictors import PlanConditionalPredictor
from sb3_mbrl.common.recurrent import RecurrentPredictor
from tests.conftest import TINY, short_swimmer

# s_{t+1} = A s_t + B a_t, a slowly decaying rotation (|eigenvalues| 0.99): one-step errors compound over 50 steps
ANGLE = 0.1
A = 0.99 * np.array([[np.cos(ANGLE), np.sin(ANGLE)], [-np.sin(ANGLE), np.cos(ANGLE)]])
B = np.array([[0.0], [0.3]])


def rotation_buffer(observation_noise: float = 0.05, n_episodes: int = 10, length: int = 100) -> TrajectoryBuffer:
    """Episodes of the toy system under random actions, the states observed with Gaussian noise."""
    rng = np.random.default_rng(0)
    buffer = TrajectoryBuffer(obs_dim=2, act_dim=1, validation_fraction=0.2)
    for _ in range(n_episodes):
        states = [rng.normal(size=2)]
        actions = rng.uniform(-1, 1, size=(length, 1))
        for action in actions:
            states.append(A @ states[-1] + B @ action)
        observed = np.array(states) + observation_noise * rng.normal(size=(length + 1, 2))
        buffer.add_episode(observed, actions, np.zeros(length))
    return buffer


def train(predictor: PlanConditionalPredictor, buffer: TrajectoryBuffer, n_steps: int) -> None:
    rng = np.random.default_rng(0)
    predictor.fit_normalizers(buffer, rng)
    optimizer = th.optim.Adam(predictor.parameters(), lr=3e-3)
    for _ in range(n_steps):
        predictor.gradient_step(predictor.sample_batch(buffer, 64, rng), optimizer)


def held_out_error(predictor: PlanConditionalPredictor, buffer: TrajectoryBuffer, n_steps: int = 50) -> float:
    """Mean squared error of F_50's final state on held-out episodes."""
    states, plans, _, final_states, _, _ = predictor._windows(
        buffer, 512, np.random.default_rng(1), validation=True, window_length=n_steps
    )
    with th.no_grad():
        return (predictor.rollout(states, plans).final_states[:, 0] - final_states).pow(2).mean().item()


def toy_settings() -> dict:
    th.manual_seed(0)
    return dict(horizon=50, net_arch=[16], activation_fn=th.nn.Tanh, predict_reward=False)


def test_sequences_are_cut_at_episode_ends_and_mark_the_terminal_step():
    buffer = TrajectoryBuffer(obs_dim=1, act_dim=1, validation_fraction=0.0)
    # states 0..4 (4 steps, terminated), then 10..13 (3 steps, truncated); action = state, reward = 2 * state
    buffer.add_episode(np.arange(5.0), np.arange(4.0), 2 * np.arange(4.0), terminated=True)
    buffer.add_episode(np.arange(10.0, 14.0), np.arange(10.0, 13.0), 2 * np.arange(10.0, 13.0))
    samples = buffer.sample_sequences(200, 3, np.random.default_rng(0))
    assert samples.states.shape == (200, 4, 1) and samples.actions.shape == (200, 3, 1)
    for states, actions, rewards, mask, terminations in zip(*samples):
        n_inside = int(mask.sum())
        start = states[0, 0]
        end = 4.0 if start < 5 else 13.0
        assert n_inside == min(3, end - start)  # cut at the episode's end
        np.testing.assert_array_equal(states[: n_inside + 1, 0], start + np.arange(n_inside + 1))
        np.testing.assert_array_equal(actions[:n_inside, 0], start + np.arange(n_inside))
        np.testing.assert_array_equal(rewards[:n_inside], 2 * (start + np.arange(n_inside)))
        assert not mask[n_inside:].any() and not rewards[n_inside:].any()
        # only the step into state 4 of the terminated episode is a termination
        expected = [1.0 if start + k + 1 == 4.0 else 0.0 for k in range(n_inside)]
        np.testing.assert_array_equal(terminations[:n_inside], expected)
    assert {start for start in samples.states[:, 0, 0]} == {0, 1, 2, 3, 10, 11, 12}


def test_bptt_lowers_its_loss_and_predicts_50_steps_better_than_one_step_training():
    buffer = rotation_buffer()
    rnn = RecurrentPredictor(2, 1, bptt_steps=50, curriculum_updates=150, **toy_settings())
    rnn.fit_normalizers(buffer, np.random.default_rng(0))
    rnn.n_updates = 150  # the full 50-step loss, before and after training
    held_out = rnn.sample_batch(buffer, 256, np.random.default_rng(2), validation=True)
    with th.no_grad():
        loss_before = rnn.loss(held_out).item()
    rnn.n_updates = 0
    train(rnn, buffer, 300)
    assert rnn.n_updates == 300 and rnn.sequence_length == 50
    with th.no_grad():
        assert rnn.loss(held_out).item() < 0.2 * loss_before
    # the same network (same initial weights) trained on one-step windows: the ACP
    acp = PlanConditionalPredictor(2, 1, plan_range=1, **toy_settings())
    train(acp, buffer, 300)
    assert held_out_error(rnn, buffer) < 0.8 * held_out_error(acp, buffer)


def test_the_curriculum_grows_the_sequences_from_one_step_to_bptt_steps():
    buffer = rotation_buffer(n_episodes=3)
    rnn = RecurrentPredictor(2, 1, bptt_steps=21, curriculum_updates=10, **toy_settings())
    rnn.fit_normalizers(buffer, np.random.default_rng(0))
    lengths = []
    optimizer = th.optim.SGD(rnn.parameters(), lr=1e-3)
    for _ in range(12):
        batch = rnn.sample_batch(buffer, 8, np.random.default_rng(0))
        lengths.append(batch[1].shape[1])
        rnn.gradient_step(batch, optimizer)
    assert lengths == [1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 21]


def test_the_gradient_is_clipped_to_max_grad_norm():
    buffer = rotation_buffer(n_episodes=3)
    rnn = RecurrentPredictor(2, 1, bptt_steps=20, curriculum_updates=0, max_grad_norm=1e-3, **toy_settings())
    rnn.fit_normalizers(buffer, np.random.default_rng(0))
    before = th.cat([p.detach().flatten().clone() for p in rnn.parameters()])
    # plain SGD with lr 1 moves the parameters by exactly the (clipped) gradient
    rnn.gradient_step(rnn.sample_batch(buffer, 32, np.random.default_rng(0)), th.optim.SGD(rnn.parameters(), lr=1.0))
    after = th.cat([p.detach().flatten() for p in rnn.parameters()])
    assert (after - before).norm().item() == pytest.approx(1e-3, rel=1e-3)


def test_rnn_needs_plan_range_one_and_valid_bptt_settings():
    with pytest.raises(ValueError, match="plan_range must be 1, got 5"):
        PCPMPC(env=short_swimmer(), predictor="rnn", **TINY)
    with pytest.raises(ValueError, match="bptt_steps must be an int >= 1, got 0"):
        RecurrentPredictor(2, 1, bptt_steps=0)
    with pytest.raises(ValueError, match="curriculum_updates must be an int >= 0, got -1"):
        RecurrentPredictor(2, 1, curriculum_updates=-1)
    with pytest.raises(ValueError, match="max_grad_norm must be a finite number, got nan"):
        RecurrentPredictor(2, 1, max_grad_norm=float("nan"))


def test_rnn_pcpmpc_learns_plans_and_reloads_to_the_same_actions(tmp_path):
    settings = {**TINY, "plan_range": 1, "n_random_episodes": 2, "validation_fraction": 0.5}
    predictor_kwargs = dict(curriculum_updates=4)
    settings["policy_kwargs"] = {**settings["policy_kwargs"], "predictor_kwargs": predictor_kwargs}
    model = PCPMPC(env=short_swimmer(), predictor="rnn", seed=0, **settings)
    model.learn(400)
    predictor = model.predictor
    assert isinstance(predictor, RecurrentPredictor) and predictor.bptt_steps == 10  # the horizon
    assert predictor.n_updates > 4 and predictor.sequence_length == 10
    assert {"val_loss", "val_horizon_state_error"} <= set(model.validation_errors())
    rollout = predictor.rollout(th.zeros(7, 8), th.zeros(7, 10, 2))
    assert rollout.final_states.shape == (7, 1, 8) and rollout.returns.shape == (7, 1)
    observations = np.stack([model.env.observation_space.sample() for _ in range(3)])
    actions, state = model.predict(observations, deterministic=True)
    model.save(tmp_path / "rnn.zip")
    loaded = PCPMPC.load(tmp_path / "rnn.zip")
    assert loaded.predictor.n_updates == predictor.n_updates
    again, again_state = loaded.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions, again)
    np.testing.assert_array_equal(state, again_state)


@pytest.mark.parametrize("planner", ["cem", "icem", "random_shooting"])
def test_rnn_plans_with_every_planner(planner):
    settings = {**TINY, "plan_range": 1}
    if planner == "random_shooting":
        settings = {key: value for key, value in settings.items() if key != "n_elites"}
    model = PCPMPC(env=short_swimmer(), predictor="rnn", planner=planner, seed=0, **settings)
    observation = model.env.observation_space.sample()
    action, _ = model.predict(observation, deterministic=True)
    assert action.shape == (2,) and np.abs(action).max() <= 1.0
    np.testing.assert_array_equal(model.predict(observation, deterministic=True)[0], action)


def test_an_epoch_of_transitions_is_bptt_steps_times_fewer_sequences_than_an_epoch_of_starts():
    buffer = rotation_buffer(n_episodes=3)  # 100-step episodes, 2 of them for training: 200 sequence starts
    starts = RecurrentPredictor(2, 1, bptt_steps=30, curriculum_updates=0, **toy_settings())
    transitions = RecurrentPredictor(
        2, 1, bptt_steps=30, curriculum_updates=0, epoch_size="transitions", **toy_settings()
    )
    assert starts.n_training_samples(buffer) == buffer.n_windows(1) == 200
    assert transitions.n_training_samples(buffer) == 7  # ceil(200 / 30): 210 predicted steps
    transitions.curriculum_updates, transitions.n_updates = 10, 5  # L = 1 + floor(29 * 0.5) = 15
    assert transitions.sequence_length == 15 and transitions.n_training_samples(buffer) == 14
    # the normalisers see the same windows whatever the epoch
    for rnn in (starts, transitions):
        rnn.fit_normalizers(buffer, np.random.default_rng(0))
    th.testing.assert_close(starts.target_normalizer.std, transitions.target_normalizer.std, rtol=0, atol=0)
    with pytest.raises(ValueError, match="epoch_size must be 'starts' or 'transitions', got 'windows'"):
        RecurrentPredictor(2, 1, epoch_size="windows")
