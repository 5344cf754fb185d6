import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_mbrl import PCPMPC
from tests.conftest import TINY, DiscreteObservationEnv, NonFiniteAfter, WalkToTheEdge, short_swimmer


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(plan_range=0), "plan_range must be an int >= 1, got 0"),
        (dict(horizon=0), "horizon must be an int >= 1, got 0"),
        (dict(n_elites=0), r"n_elites must be an int >= 1 and <= n_candidates=50, got 0"),
        (dict(n_elites=51), r"n_elites must be an int >= 1 and <= n_candidates=50, got 51"),
        (dict(objective="speed"), r"objective must be one of \['reward', 'x_progress'\] .*, got 'speed'"),
        (
            dict(predictor="gp"),
            r"predictor must be one of \['mujoco', 'pcp', 'pe_pcp', 'rnn'\] or a Predictor subclass, got 'gp'",
        ),
        (
            dict(planner="mppi"),
            r"planner must be one of \['cem', 'icem', 'random_shooting'\] or a Planner subclass, got 'mppi'",
        ),
        (dict(planning_action_noise=-0.1), r"planning_action_noise must be >= 0.0, got -0.1"),
        (dict(plan_range=2.5), r"plan_range must be an int, got 2.5 \(float\)"),
        (dict(n_candidates=50.0), r"n_candidates must be an int, got 50.0 \(float\)"),
        (dict(n_epochs=True), r"n_epochs must be an int, got True \(bool\)"),
        (dict(candidate_std=float("nan")), "candidate_std must be a finite number, got nan"),
        (dict(candidate_std=float("inf")), "candidate_std must be a finite number, got inf"),
        (dict(learning_rate=float("nan")), "learning_rate must be a finite number, got nan"),
        (dict(planning_action_noise=float("inf")), "planning_action_noise must be a finite number, got inf"),
        (dict(validation_fraction=1.0), r"validation_fraction must be in \[0.0, 1.0\), got 1.0"),
        (dict(policy_kwargs=dict(net_arch=[64, 32.5])), r"net_arch must be an int, got 32.5"),
        (dict(buffer_size=10), r"buffer_size=10 is smaller than one episode of this env \(max_episode_steps=1000\)"),
        (dict(objective="x_progress"), "objective='x_progress' needs x_index"),
        (dict(objective="x_progress", x_index=8), r"x_index must be in \[0, 8\) for this observation space, got 8"),
    ],
)
def test_bad_hyperparameters_raise_at_construction(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PCPMPC("Swimmer-v5", **kwargs)


def test_bad_spaces_raise_at_construction():
    with pytest.raises(ValueError, match="env: PCPMPC needs a Box action space, got Discrete"):
        PCPMPC("CartPole-v1")
    with pytest.raises(ValueError, match="env: PCPMPC needs a 1-D Box observation space, got Discrete"):
        PCPMPC(DiscreteObservationEnv())
    unbounded = gym.wrappers.TransformAction(
        short_swimmer(), lambda a: a, gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    )
    with pytest.raises(ValueError, match="finite bounds"):
        PCPMPC(unbounded)


def test_x_progress_with_x_in_the_observation():
    env = gym.make("Swimmer-v5", exclude_current_positions_from_observation=False, max_episode_steps=50)
    model = PCPMPC(env, objective="x_progress", x_index=0, **TINY)
    assert model.policy.predictor.output_dim == 10  # the state only: no reward head
    actions, _ = model.predict(np.zeros((1, 10)))
    assert actions.shape == (1, 2)


def _saved_files(model, tmp_path):
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "dataset.pkl")
    return {name: (tmp_path / name).read_bytes() for name in ("model.zip", "dataset.pkl")}


def test_non_finite_observation_stops_training_and_keeps_saved_files(tmp_path):
    model = PCPMPC(NonFiniteAfter(short_swimmer(), bad_step=10**9), seed=0, **TINY)
    model.learn(total_timesteps=500)
    saved = _saved_files(model, tmp_path)
    n_transitions = model.replay_buffer.n_transitions
    model.get_env().envs[0].env.bad_step = 0  # every further step of the env is NaN
    with pytest.raises(ValueError, match="non-finite observation"):
        model.learn(total_timesteps=100, reset_num_timesteps=False)
    assert model.replay_buffer.n_transitions == n_transitions  # nothing non-finite got into the dataset
    assert {name: (tmp_path / name).read_bytes() for name in saved} == saved
    PCPMPC.load(tmp_path / "model.zip").load_replay_buffer(tmp_path / "dataset.pkl")


def test_non_finite_observation_in_predict():
    model = PCPMPC(short_swimmer(), **TINY)
    with pytest.raises(ValueError, match="observation contains non-finite values"):
        model.predict(np.full((1, 8), np.nan))


def test_diverging_fit_stops_with_clear_error_and_restores_the_predictor(tmp_path):
    model = PCPMPC(short_swimmer(), seed=0, **{**TINY, "learning_rate": 1e12})
    model.learn(total_timesteps=500)  # random episodes only: no fit yet
    saved = _saved_files(model, tmp_path)
    before = {k: v.clone() for k, v in model.policy.predictor.state_dict().items()}
    with pytest.raises(RuntimeError, match="fit diverged"):
        model.learn(total_timesteps=100, reset_num_timesteps=False)
    after = model.policy.predictor.state_dict()  # weights and normalisers as before the fit
    assert all(th.equal(before[k], after[k]) for k in before)
    assert {name: (tmp_path / name).read_bytes() for name in saved} == saved


def test_vec_normalize_is_refused_with_what_to_do():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(make_vec_env(short_swimmer, n_envs=1))
    with pytest.raises(ValueError, match=r"VecNormalize.*normalise inside their predictor.*normalize: false"):
        PCPMPC(env, **TINY)
    model = PCPMPC(make_vec_env(short_swimmer, n_envs=1), **TINY)
    with pytest.raises(ValueError, match="VecNormalize"):
        model.set_env(env)


def test_buffer_size_that_cannot_hold_the_data_names_buffer_size():
    with pytest.raises(ValueError, match=r"buffer_size=50 is smaller than one episode .*max_episode_steps=100"):
        PCPMPC(short_swimmer(), **{**TINY, "buffer_size": 50})
    # an env whose episode length the constructor cannot know: D keeps only the last 20-step episode, which is
    # held out, and the fit says that buffer_size is the cause
    env = gym.wrappers.TimeLimit(WalkToTheEdge(edge=100.0), max_episode_steps=20)
    model = PCPMPC(env, seed=0, **{**TINY, "buffer_size": 10})
    with pytest.raises(RuntimeError, match="buffer_size=10 keeps too few transitions"):
        model.learn(total_timesteps=200)
