import numpy as np
import pytest

from sb3_mbrl.common.buffers import TrajectoryBuffer


def labelled_episode(episode_id: int, length: int):
    """states [episode_id, t], actions [episode_id, t], rewards t: every value says where it came from."""
    t = np.arange(length + 1, dtype=np.float32)
    states = np.stack([np.full_like(t, episode_id), t], axis=1)
    actions = states[:-1].copy()
    return states, actions, t[:-1].copy()


def test_windows_never_cross_episodes_and_match_raw_data():
    buffer = TrajectoryBuffer(obs_dim=2, act_dim=2, validation_fraction=0.0)
    lengths = [7, 3, 12, 1, 9]
    for episode_id, length in enumerate(lengths):
        buffer.add_episode(*labelled_episode(episode_id, length))
    plan_range = 4
    assert buffer.n_windows(4) == sum(max(n - 3, 0) for n in lengths)
    rng = np.random.default_rng(0)
    batch = buffer.sample_windows(5000, plan_range, [4, 2], rng)
    episode, t = batch.states[:, 0], batch.states[:, 1]
    n = batch.n_steps
    assert set(np.unique(n)) == {2, 4}
    np.testing.assert_array_equal(batch.next_states[:, 0], episode)  # same episode
    np.testing.assert_array_equal(batch.next_states[:, 1], t + n)  # R' steps later
    assert (t + n <= np.array(lengths)[episode.astype(int)]).all()  # never past the episode's end
    steps = np.arange(plan_range)[None]
    used = steps < n[:, None]
    np.testing.assert_array_equal(batch.actions[..., 1][used], (t[:, None] + steps)[used])
    np.testing.assert_array_equal(batch.actions[..., 0][used], np.broadcast_to(episode[:, None], used.shape)[used])
    assert (batch.actions[~used] == 0).all()  # the intermediate variant's padding
    np.testing.assert_allclose(batch.reward_sums, n * t + n * (n - 1) / 2)  # sum of t..t+R'-1
    # every valid start of length 4 is reachable, uniformly
    starts = {(int(e), int(s)) for e, s, k in zip(episode, t, n) if k == 4}
    assert starts == {(e, s) for e, n_ in enumerate(lengths) for s in range(n_ - 3)}


def test_split_is_by_episode_and_eviction_drops_oldest():
    buffer = TrajectoryBuffer(obs_dim=2, act_dim=2, buffer_size=50, validation_fraction=0.2)
    for episode_id in range(10):
        buffer.add_episode(*labelled_episode(episode_id, 10))
    assert buffer.n_transitions == 50 and len(buffer) == 5  # the five newest episodes
    assert buffer.episodes[0][0][0, 0] == 5
    train_ids = set(buffer.states(validation=False)[:, 0])
    validation_ids = set(buffer.states(validation=True)[:, 0])
    assert validation_ids == {7} and train_ids == {5, 6, 8, 9}  # one of every 5 episodes (2, 7, ...) is held out
    rng = np.random.default_rng(1)
    assert set(buffer.sample_windows(200, 3, [3], rng, validation=True).states[:, 0]) == {7}


def test_bad_episodes_are_refused():
    buffer = TrajectoryBuffer(obs_dim=2, act_dim=2)
    states, actions, rewards = labelled_episode(0, 5)
    with pytest.raises(ValueError, match="T \\+ 1 states"):
        buffer.add_episode(states[:-1], actions, rewards)
    states[2, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        buffer.add_episode(states, actions, rewards)
    assert len(buffer) == 0
    with pytest.raises(ValueError, match="no training episode"):
        buffer.sample_windows(4, 3, [3], np.random.default_rng(0))
