"""The probabilistic ensemble PCP, PETS, pessimism, holdout early stopping and the exploitation gap."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_mbrl import PCPMPC, PETS
from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.ensemble import ProbabilisticEnsemblePCP
from sb3_mbrl.common.exploitation import exploitation_gap
from sb3_mbrl.common.objectives import RewardObjective
from sb3_mbrl.common.predictors import Rollout
from tests.conftest import TINY, short_swimmer

# s_{t+1} = A s_t + B a_t (+ noise): a toy system whose episodes fill a dataset
A = np.array([[0.9, 0.1], [-0.1, 0.9]])
B = np.array([[0.0], [0.5]])


def toy_buffer(noise_std: float = 0.0, n_episodes: int = 12, length: int = 100, seed: int = 0) -> TrajectoryBuffer:
    rng = np.random.default_rng(seed)
    buffer = TrajectoryBuffer(obs_dim=2, act_dim=1, validation_fraction=0.0)
    for _ in range(n_episodes):
        states = [rng.normal(size=2)]
        actions = rng.uniform(-1, 1, size=(length, 1))
        for action in actions:
            states.append(A @ states[-1] + B @ action + noise_std * rng.normal(size=2))
        buffer.add_episode(np.array(states), actions, np.zeros(length))
    return buffer


def fit(predictor: ProbabilisticEnsemblePCP, buffer: TrajectoryBuffer, n_steps: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    predictor.fit_normalizers(buffer, rng)
    optimizer = th.optim.Adam(predictor.parameters(), lr=3e-3)
    for _ in range(n_steps):
        loss = predictor.loss(predictor.sample_batch(buffer, 128, rng))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


def toy_ensemble(**kwargs) -> ProbabilisticEnsemblePCP:
    th.manual_seed(0)
    settings = dict(plan_range=1, horizon=1, net_arch=[64, 64], activation_fn=th.nn.SiLU, predict_reward=False)
    return ProbabilisticEnsemblePCP(2, 1, **{**settings, **kwargs})


def member_means(predictor: ProbabilisticEnsemblePCP, states: np.ndarray, actions: np.ndarray) -> th.Tensor:
    """Every member's mean next state for the same inputs, ``(ensemble_size, batch, 2)``."""
    members = predictor.ensemble_size
    states = th.as_tensor(states, dtype=th.float32).expand(members, *states.shape)
    actions = th.as_tensor(actions, dtype=th.float32)[:, None].expand(members, len(actions), 1, 1)
    with th.no_grad():
        mean, _, _ = predictor.forward_normalized(states, actions)
        return states + predictor.target_normalizer.denormalize(mean)


def test_bootstrap_members_differ_and_agree_on_the_data_they_all_saw():
    buffer = toy_buffer()
    predictor = toy_ensemble(probabilistic=False)
    weights = predictor.bootstrap_weights(buffer)
    assert weights.shape == (5, 12) and len({tuple(row) for row in weights}) == 5  # each member its own resample
    assert np.array_equal(weights, predictor.bootstrap_weights(buffer))  # fixed once drawn
    fit(predictor, buffer, 1500)
    rng = np.random.default_rng(1)
    seen = buffer.states()[rng.integers(len(buffer.states()), size=256)]
    actions = rng.uniform(-1, 1, size=(256, 1))
    truth = seen @ A.T + actions @ B.T
    inside = member_means(predictor, seen, actions)
    # every member fits the shared data: close to the truth and to each other
    assert (inside - th.as_tensor(truth, dtype=th.float32)).abs().max() < 0.1
    far = member_means(predictor, 8.0 * seen, actions)  # states far outside D
    inside_spread = inside.std(dim=0).mean()
    assert far.std(dim=0).mean() > 5.0 * inside_spread
    assert not th.equal(predictor.mean_head.weight[0], predictor.mean_head.weight[1])


def test_nll_training_recovers_a_known_noise_std():
    noise_std = 0.3
    buffer = toy_buffer(noise_std=noise_std, n_episodes=20)
    predictor = toy_ensemble(ensemble_size=2, n_particles=2, bootstrap=False)
    fit(predictor, buffer, 3000)
    states = th.as_tensor(buffer.states()[:512], dtype=th.float32).expand(2, 512, 2)
    actions = th.zeros(2, 512, 1, 1)
    with th.no_grad():
        _, log_var, _ = predictor.forward_normalized(states, actions)
    predicted_std = th.exp(0.5 * log_var) * predictor.target_normalizer.std
    assert predicted_std.mean().item() == pytest.approx(noise_std, rel=0.15)


def constant_members(propagation: str) -> ProbabilisticEnsemblePCP:
    """Deterministic members whose member m moves the first coordinate by exactly m per step."""
    predictor = toy_ensemble(ensemble_size=3, n_particles=6, propagation=propagation, probabilistic=False)
    with th.no_grad():
        for parameter in predictor.mean_head.parameters():
            parameter.zero_()
        predictor.mean_head.bias[:, 0, 0] = th.arange(3.0)
    return predictor


def test_ts_inf_keeps_each_particle_on_its_member_and_ts_1_mixes():
    states = th.zeros(4, 2)
    plans = th.zeros(4, 8, 1)
    generator = th.Generator().manual_seed(0)
    final = constant_members("ts_inf").rollout(states, plans, generator).final_states[..., 0]
    # particle p carried member p mod 3 through all 8 steps
    assert th.equal(final, th.tensor([0.0, 8.0, 16.0, 0.0, 8.0, 16.0]).expand(4, 6))
    mixed = constant_members("ts_1").rollout(states, plans, generator).final_states[..., 0]
    assert not th.isin(mixed, th.tensor([0.0, 8.0, 16.0])).all()
    assert mixed.sum() == 8 * (0.0 + 1.0 + 2.0) * 8  # every step deals 8 of the 24 particles to each member


def test_pessimism_scores_mean_minus_kappa_std_of_the_particles():
    returns = th.tensor([[1.0, 3.0], [2.0, 2.0]])
    rollout = Rollout(th.zeros(2, 2, 1), returns)
    assert th.equal(RewardObjective()(th.zeros(2, 1), rollout), th.tensor([2.0, 2.0]))
    assert th.equal(RewardObjective(pessimism=2.0)(th.zeros(2, 1), rollout), th.tensor([0.0, 2.0]))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(ensemble_size=5, n_particles=7), "n_particles must be a multiple of ensemble_size=5"),
        (dict(propagation="ts_2"), "propagation must be one of"),
        (dict(ensemble_size=0), "ensemble_size must be an int >= 1"),
    ],
)
def test_bad_ensemble_settings_raise_naming_the_parameter(kwargs, message):
    with pytest.raises(ValueError, match=message):
        toy_ensemble(**kwargs)


def test_episode_weights_draw_windows_only_from_weighted_episodes():
    buffer = toy_buffer(n_episodes=3, length=20)
    samples = buffer.sample_windows(400, 1, [1], np.random.default_rng(0), episode_weights=np.array([0.0, 1.0, 0.0]))
    second = buffer.episodes[1][0]
    assert all((second == state).all(axis=1).any() for state in samples.states)


def tiny_ensemble_pcpmpc(**kwargs) -> PCPMPC:
    predictor_kwargs = dict(ensemble_size=2, n_particles=4)
    policy_kwargs = {**TINY["policy_kwargs"], "predictor_kwargs": predictor_kwargs}
    settings = {**TINY, "policy_kwargs": policy_kwargs, "n_random_episodes": 2, "validation_fraction": 0.5}
    return PCPMPC(env=short_swimmer(), predictor="pe_pcp", seed=0, **{**settings, **kwargs})


def test_ensemble_pcpmpc_learns_logs_member_errors_and_reloads_to_the_same_actions(tmp_path):
    model = tiny_ensemble_pcpmpc()
    model.learn(500)
    errors = model.validation_errors()
    assert {"val_nll_member_0", "val_mse_member_1", "val_horizon_state_std", "val_horizon_return_std"} <= set(errors)
    assert errors["val_horizon_state_std"] > 0.0  # the particles spread
    observations = np.stack([model.env.observation_space.sample() for _ in range(3)])
    actions, state = model.predict(observations, deterministic=True)
    model.save(tmp_path / "ensemble.zip")
    loaded = PCPMPC.load(tmp_path / "ensemble.zip")
    again, again_state = loaded.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions, again)
    np.testing.assert_array_equal(state, again_state)
    np.testing.assert_array_equal(
        loaded.predictor.bootstrap_weights(model.replay_buffer), model.predictor.bootstrap_weights(model.replay_buffer)
    )


def test_pets_learns_with_one_step_members_and_reloads_to_the_same_actions(tmp_path):
    model = PETS(
        short_swimmer(50),
        horizon=6,
        ensemble_size=2,
        n_particles=2,
        n_candidates=12,
        n_elites=3,
        seed=0,
        n_random_episodes=2,
        policy_kwargs=dict(net_arch=[16]),
    )
    model.learn(300)
    assert model.predictor.plan_range == 1 and model.predictor.n_particles == 2
    assert isinstance(model.policy.predictor.trunk[1], th.nn.SiLU)  # Chua et al.'s swish
    observation = model.env.observation_space.sample()
    action, _ = model.predict(observation, deterministic=True)
    model.save(tmp_path / "pets.zip")
    np.testing.assert_array_equal(PETS.load(tmp_path / "pets.zip").predict(observation, deterministic=True)[0], action)


def test_early_stopping_ends_a_fit_before_n_epochs():
    model = tiny_ensemble_pcpmpc(n_epochs=200, early_stopping_patience=2, n_random_episodes=4)
    model.set_logger(configure(None, []))
    model.learn(400)  # the random episodes only: D holds training and held-out episodes
    losses = model.fit_predictor()
    assert 3 <= len(losses) < 200


def test_exploitation_gap_is_zero_for_the_exact_model():
    model = PCPMPC(short_swimmer(), predictor="mujoco", horizon=10, n_candidates=8, n_elites=2, seed=0)
    gap = exploitation_gap(model, n_steps=20, measure_every=5)
    assert gap["n_measured"] == 4
    assert gap["exploitation_gap"] == pytest.approx(0.0, abs=1e-9) and gap["abs_exploitation_gap"] < 1e-9
    assert gap["predicted_return"] != 0.0
