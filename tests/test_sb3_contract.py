"""
Stable-Baselines3's contract, for every algorithm the package ships (``sb3_mbrl.zoo.MPC_ALGOS``): what SB3's own
test_save_load, test_predict, test_spaces, test_logger, test_callbacks and test_custom_policy check of SB3's
algorithms, checked here of the MPC algorithms.
"""

import copy
import io

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    EveryNTimesteps,
    LogEveryNTimesteps,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnNoModelImprovement,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.sb2_compat.rmsprop_tf_like import RMSpropTFLike

from sb3_mbrl.zoo import MPC_ALGOS

EPISODE_STEPS = 20

# small settings of each algorithm, for a learn() of a few hundred steps
SHARED = dict(horizon=4, n_candidates=8, n_elites=2, n_random_episodes=2, n_epochs=2, policy_kwargs=dict(net_arch=[16]))
SMALL = {
    "pcpmpc": dict(SHARED, plan_range=2, episodes_per_iteration=1, batch_size=32),
    "pets": dict(SHARED, ensemble_size=2, n_particles=2),
    # the terminal value trained (and used) from the 40th transition on
    "pcpmpc_value": dict(
        SHARED,
        plan_range=2,
        episodes_per_iteration=1,
        batch_size=32,
        terminal_value="sac",
        value_kwargs=dict(batch_size=16, policy_kwargs=dict(net_arch=[16])),
        value_learning_starts=40,
    ),
}
# the zoo's --algo names: the same class may be shipped under two names, with different settings
ALGORITHMS = list(MPC_ALGOS)


class PointMass(gym.Env):
    """
    A mass on a line pushed towards x=1 (reward -|x - 1|), with ``info["is_success"]`` at the episode's end, Box spaces
    of the given dtype, asymmetric action bounds that are not float32 numbers, and a step that refuses any action
    outside its action space (wrong dtype included).
    """

    def __init__(self, dtype: type = np.float32):
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), dtype)
        self.action_space = spaces.Box(np.array([-0.3, -1.0]), np.array([0.7, 0.1]), dtype=dtype)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.1, 0.1, 2)
        self.steps = 0
        return self.state.astype(self.observation_space.dtype), {}

    def step(self, action):
        if not (isinstance(action, np.ndarray) and action.dtype == self.action_space.dtype):
            raise TypeError(f"action must be an array of {self.action_space.dtype}, got {action!r}")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is outside the action space {self.action_space}")
        self.state = self.state + np.array([0.2 * action[0], 0.05 * action[1]])
        self.steps += 1
        distance = abs(self.state[0] - 1.0)
        info = {"is_success": distance < 0.5} if self.steps == EPISODE_STEPS else {}
        return self.state.astype(self.observation_space.dtype), -distance, False, False, info


def point_mass(dtype: type = np.float32) -> gym.Env:
    return Monitor(gym.wrappers.TimeLimit(PointMass(dtype), max_episode_steps=EPISODE_STEPS))


def make_model(algorithm: str, env=None, **kwargs):
    settings = {**SMALL[algorithm], **kwargs}
    if "policy_kwargs" in kwargs:
        settings["policy_kwargs"] = {**SMALL[algorithm]["policy_kwargs"], **kwargs["policy_kwargs"]}
    return MPC_ALGOS[algorithm](env if env is not None else point_mass(), seed=0, **settings)


def observations(n: int = 3, dtype: type = np.float32) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, (n, 2)).astype(dtype)


def test_every_shipped_algorithm_is_checked_here():
    assert set(ALGORITHMS) == set(SMALL), "give each algorithm of sb3_mbrl.zoo.MPC_ALGOS small settings in SMALL"
    assert make_model("pcpmpc_value").learn(100).policy.uses_value  # its checks run with the value in the objective


# ---------------------------------------------------------------- save / load


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_model_saved_to_a_path_or_a_file_object_reproduces_actions(algorithm, tmp_path):
    model = make_model(algorithm)
    model.learn(100)
    actions, state = model.predict(observations(), deterministic=True)
    model.save(tmp_path / "model")
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    for loaded in (MPC_ALGOS[algorithm].load(tmp_path / "model.zip"), MPC_ALGOS[algorithm].load(buffer)):
        again, again_state = loaded.predict(observations(), deterministic=True)
        np.testing.assert_array_equal(actions, again)
        np.testing.assert_array_equal(state, again_state)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_policy_saved_alone_loads_alone_and_reproduces_actions(algorithm, tmp_path):
    model = make_model(algorithm)
    model.learn(100)
    actions, state = model.predict(observations(), deterministic=True)
    model.policy.save(tmp_path / "policy.pkl")
    policy = type(model.policy).load(tmp_path / "policy.pkl", device="cpu")
    again, again_state = policy.predict(observations(), deterministic=True)
    np.testing.assert_array_equal(actions, again)
    np.testing.assert_array_equal(state, again_state)
    assert type(policy.optimizer) is type(model.policy.optimizer)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_dataset_saved_to_a_file_object_loads_back(algorithm):
    model = make_model(algorithm)
    model.learn(60)
    file = io.BytesIO()
    model.save_replay_buffer(file)
    file.seek(0)
    other = make_model(algorithm)
    other.load_replay_buffer(file)
    assert other.replay_buffer.n_transitions == model.replay_buffer.n_transitions == 60
    np.testing.assert_array_equal(other.replay_buffer.episodes[0][0], model.replay_buffer.episodes[0][0])


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_get_and_set_parameters_round_trip(algorithm, tmp_path):
    model = make_model(algorithm)
    model.learn(100)
    obs = observations()
    actions, _ = model.predict(obs, deterministic=True)
    # get_parameters holds the live tensors (as in SB3): a copy keeps the original values
    original = copy.deepcopy(model.get_parameters())
    expected = {"policy", "policy.optimizer"}
    if SMALL[algorithm].get("terminal_value") == "sac":  # SAC's optimizers beside the policy (its networks are in it)
        expected |= {
            f"value_learner.model.{name}" for name in ("actor.optimizer", "critic.optimizer", "ent_coef_optimizer")
        }
    assert set(original) == expected
    # non-float entries (the predictor's flags) travel unchanged; the float ones are changed
    assert any(not value.is_floating_point() for value in original["policy"].values())
    changed = {
        key: value + 0.5 if value.is_floating_point() and not key.startswith("action_") else value.clone()
        for key, value in original["policy"].items()
    }
    model.set_parameters({"policy": changed}, exact_match=False)
    for key, value in model.get_parameters()["policy"].items():
        assert value.dtype == changed[key].dtype
        th.testing.assert_close(value, changed[key], rtol=0, atol=0)
    assert not np.array_equal(model.predict(obs, deterministic=True)[0], actions)
    with pytest.raises(ValueError, match="policy.optimizer"):
        model.set_parameters({"policy": original["policy"]}, exact_match=True)
    model.set_parameters(original, exact_match=True)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], actions)
    # from a saved model's file
    model.save(tmp_path / "model.zip")
    model.set_parameters({"policy": changed}, exact_match=False)
    model.set_parameters(tmp_path / "model.zip")
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], actions)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_setting_parameters_never_writes_into_the_env(algorithm):
    env = point_mass()
    model = make_model(algorithm, env)
    parameters = model.get_parameters()
    parameters["policy"]["action_low"] = th.tensor([5.0, 5.0])
    model.set_parameters(parameters, exact_match=False)
    np.testing.assert_array_equal(env.action_space.low, np.array([-0.3, -1.0], np.float32))
    np.testing.assert_array_equal(model.env.action_space.low, np.array([-0.3, -1.0], np.float32))
    assert env.action_space.contains(env.action_space.sample())


# ---------------------------------------------------------------- predict and spaces


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_predict_returns_the_action_space_dtype_and_shape_inside_its_bounds(algorithm, dtype):
    env = point_mass(dtype)
    model = make_model(algorithm, env)
    # learn() steps the strict env: every action it was given was in its action space, of its dtype
    model.learn(100)
    single, _ = model.predict(observations(1, dtype)[0])
    assert single.shape == (2,) and single.dtype == dtype and env.action_space.contains(single)
    batch, state = model.predict(observations(5, dtype), deterministic=True)
    assert batch.shape == (5, 2) and batch.dtype == dtype
    assert all(env.action_space.contains(action) for action in batch)
    assert state.shape == model.planner.warm_start_shape(5)
    vec_env = make_vec_env(lambda: point_mass(dtype), n_envs=2)
    vec_actions, _ = model.predict(vec_env.reset())
    assert vec_actions.shape == (2, 2) and vec_actions.dtype == dtype


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_predict_on_a_gymnasium_reset_tuple_says_the_apis_were_mixed(algorithm):
    env = point_mass()
    model = make_model(algorithm, env)
    with pytest.raises(ValueError, match="mixing the Gymnasium API with SB3's VecEnv API"):
        model.predict(env.reset(seed=0))


# ---------------------------------------------------------------- logger


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_logger_writes_sb3_keys_and_tensorboard(algorithm, tmp_path):
    model = make_model(algorithm, tensorboard_log=str(tmp_path / "tb"))
    model.learn(200, tb_log_name="run")
    assert list((tmp_path / "tb" / "run_1").glob("events.out.tfevents*"))
    model = make_model(algorithm)
    model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    model.learn(200)
    progress = pd.read_csv(tmp_path / "csv" / "progress.csv")
    for key in [
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "rollout/success_rate",
        "time/fps",
        "time/iterations",
        "time/time_elapsed",
        "time/total_timesteps",
        "train/loss",
        "train/learning_rate",
        "train/n_updates",
    ]:
        assert key in progress and progress[key].notna().any(), key
    # every ended episode of PointMass reports is_success: the rate is a fraction of them
    assert progress["rollout/success_rate"].dropna().between(0, 1).all()
    assert progress["time/total_timesteps"].iloc[-1] == 200


# ---------------------------------------------------------------- callbacks


class CountCalls(BaseCallback):
    def __init__(self):
        super().__init__()
        self.events = {"training_start": 0, "rollout_start": 0, "step": 0, "rollout_end": 0, "training_end": 0}

    def _on_training_start(self) -> None:
        self.events["training_start"] += 1

    def _on_rollout_start(self) -> None:
        self.events["rollout_start"] += 1

    def _on_step(self) -> bool:
        self.events["step"] += 1
        return True

    def _on_rollout_end(self) -> None:
        self.events["rollout_end"] += 1

    def _on_training_end(self) -> None:
        self.events["training_end"] += 1


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_base_callback_events_callback_list_and_function_callbacks(algorithm):
    counter, calls = CountCalls(), []
    model = make_model(algorithm)
    model.learn(100, callback=[counter, CountCalls()])
    assert counter.events["step"] == 100 and counter.events["training_start"] == counter.events["training_end"] == 1
    assert counter.events["rollout_start"] == counter.events["rollout_end"] >= 2
    # a plain function is SB3's ConvertCallback: called with (locals, globals), False stops training
    model.learn(100, callback=lambda local, _: calls.append(local["self"].num_timesteps) or len(calls) < 30)
    assert len(calls) == 30 and model.num_timesteps == 30


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_log_every_n_timesteps_dumps_the_logs(algorithm, tmp_path):
    model = make_model(algorithm)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, callback=LogEveryNTimesteps(n_steps=64), log_interval=None)
    progress = pd.read_csv(tmp_path / "progress.csv")
    assert progress["time/total_timesteps"].tolist() == [64, 128, 192, 256]


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_checkpoint_callback_saves_model_and_dataset(algorithm, tmp_path):
    model = make_model(algorithm)
    checkpoint = CheckpointCallback(save_freq=50, save_path=str(tmp_path), name_prefix="m", save_replay_buffer=True)
    model.learn(100, callback=checkpoint)
    assert (tmp_path / "m_100_steps.zip").exists() and (tmp_path / "m_replay_buffer_100_steps.pkl").exists()
    loaded = MPC_ALGOS[algorithm].load(tmp_path / "m_100_steps.zip", env=point_mass())
    loaded.load_replay_buffer(tmp_path / "m_replay_buffer_100_steps.pkl")
    assert loaded.replay_buffer.n_transitions == 100
    np.testing.assert_array_equal(
        loaded.predict(observations(), deterministic=True)[0], model.predict(observations(), deterministic=True)[0]
    )


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_eval_callback_evaluates_and_its_stop_callbacks_stop(algorithm, tmp_path):
    model = make_model(algorithm)
    evaluation = EvalCallback(
        point_mass(), eval_freq=40, n_eval_episodes=1, log_path=str(tmp_path), best_model_save_path=str(tmp_path)
    )
    model.learn(120, callback=evaluation)
    assert len(np.load(tmp_path / "evaluations.npz")["timesteps"]) == 3 and (tmp_path / "best_model.zip").exists()
    # any return beats -inf: the first evaluation stops training
    stop = StopTrainingOnRewardThreshold(reward_threshold=-np.inf)
    model.learn(1000, callback=EvalCallback(point_mass(), callback_on_new_best=stop, eval_freq=40, n_eval_episodes=1))
    assert model.num_timesteps == 40
    no_improvement = StopTrainingOnNoModelImprovement(max_no_improvement_evals=1)
    deterministic_eval = EvalCallback(point_mass(), callback_after_eval=no_improvement, eval_freq=20, n_eval_episodes=1)
    model.learn(1000, callback=deterministic_eval)
    assert model.num_timesteps < 1000


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_stop_on_max_episodes_every_n_timesteps_and_progress_bar(algorithm):
    model = make_model(algorithm, make_vec_env(point_mass, n_envs=2))
    model.learn(1000, callback=StopTrainingOnMaxEpisodes(max_episodes=3))
    # each env stops after 3 episodes of its own: 3 * 20 steps on each of 2 envs
    assert model.num_timesteps == 2 * 3 * EPISODE_STEPS
    counter = CountCalls()
    model.learn(100, callback=CallbackList([EveryNTimesteps(n_steps=20, callback=counter)]), progress_bar=True)
    assert counter.events["step"] == 5


# ---------------------------------------------------------------- custom optimizers and networks


@pytest.mark.parametrize(
    "optimizer_class, optimizer_kwargs",
    [(th.optim.SGD, None), (th.optim.SGD, dict(momentum=0.9)), (RMSpropTFLike, dict(eps=1e-5)), (th.optim.Adam, {})],
)
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_custom_optimizer_gets_only_what_the_user_gave_it(algorithm, optimizer_class, optimizer_kwargs, tmp_path):
    policy_kwargs = dict(optimizer_class=optimizer_class, optimizer_kwargs=optimizer_kwargs)
    model = make_model(algorithm, policy_kwargs=policy_kwargs)
    optimizer = model.policy.optimizer
    assert type(optimizer) is optimizer_class
    expected = {**type(optimizer)([th.zeros(1, requires_grad=True)], lr=1e-3).defaults, **(optimizer_kwargs or {})}
    assert optimizer.defaults == expected
    model.learn(100)
    model.save(tmp_path / "model.zip")
    loaded = MPC_ALGOS[algorithm].load(tmp_path / "model.zip")
    assert type(loaded.policy.optimizer) is optimizer_class
    assert loaded.policy.optimizer_kwargs == (optimizer_kwargs or {})
    assert all(loaded.policy.optimizer.defaults[key] == value for key, value in expected.items())


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_default_optimizer_is_amsgrad(algorithm):
    optimizer = make_model(algorithm).policy.optimizer
    assert type(optimizer) is th.optim.Adam and optimizer.defaults["amsgrad"] is True


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_net_arch_and_activation_from_policy_kwargs(algorithm):
    model = make_model(algorithm, policy_kwargs=dict(net_arch=[8, 12], activation_fn=th.nn.Tanh))
    modules = list(model.policy.predictor.modules())
    assert sum(isinstance(module, th.nn.Tanh) for module in modules) == 2
    # the first two weight matrices are the hidden layers: Linear (out, in), the ensemble's (members, in, out)
    layers = [module for module in modules if isinstance(getattr(module, "weight", None), th.Tensor)][:2]
    widths = [layer.out_features if isinstance(layer, th.nn.Linear) else layer.weight.shape[-1] for layer in layers]
    assert widths == [8, 12]
    model.learn(60)
