"""Value-guided planning: the terminal value in the objective, its learners (SAC, TD3, n-step TD) and their persistence."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from torch import nn

from sb3_mbrl import PCPMPC, PETS
from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.policies import MPCPolicy
from sb3_mbrl.common.predictors import PlanConditionalPredictor, Predictor, Rollout, chunk_discount
from sb3_mbrl.common.values import (
    DatasetReplayBuffer,
    TDValueLearner,
    TerminalValue,
    discounted_returns_to_go,
)
from tests.test_sb3_contract import point_mass

HORIZON = 4


class Walk(Predictor):
    """s_{t+H} = s_t + sum of the plan's actions (1-D); each step pays ``-0.01 a``: moving down pays a little."""

    def __init__(self, obs_dim, act_dim, alive: float | None = None, **kwargs):
        super().__init__()
        self.dummy = nn.Parameter(th.zeros(1))  # an optimizer needs a parameter
        self.alive = alive

    def rollout(self, states, plans, generator=None, discount=1.0):
        rewards = -0.01 * plans[..., 0]
        discounts = discount ** th.arange(plans.shape[1], dtype=th.float32)
        alive = None if self.alive is None else th.full((len(states), 1), self.alive)
        return Rollout((states + plans.sum(dim=1))[:, None], (rewards * discounts).sum(dim=1)[:, None], alive)


class Position(TerminalValue):
    """V(s) = s, recording where it was evaluated; its actor always pushes up (+1)."""

    has_actor = True

    def __init__(self):
        super().__init__()
        self.ready = True
        self.seen: list[th.Tensor] = []

    def values(self, states):
        self.seen.append(states.clone())
        return states[:, 0]

    def actions(self, states):
        return th.ones(len(states), 1)


def walk_policy(value: bool, alive: float | None = None, **kwargs) -> MPCPolicy:
    return MPCPolicy(
        spaces.Box(-np.inf, np.inf, (1,), np.float32),
        spaces.Box(-1.0, 1.0, (1,), np.float32),
        lambda _: 1e-3,
        predictor_class=Walk,
        predictor_kwargs=dict(alive=alive),
        planner_class="random_shooting",
        planner_kwargs=dict(horizon=HORIZON, n_candidates=64),
        value_function_class=Position if value else None,
        discount=0.9 if value else 1.0,
        **kwargs,
    )


UP, DOWN = th.ones(HORIZON, 1), -th.ones(HORIZON, 1)


def test_terminal_value_changes_which_plan_wins_where_only_the_final_state_pays():
    observations, plans = th.zeros(1, 1), th.stack([UP, DOWN])[None]
    without = walk_policy(value=False).score(observations, plans)
    with_value = walk_policy(value=True).score(observations, plans)
    assert without[0, 1] > without[0, 0]  # H steps of reward: going down pays
    assert with_value[0, 0] > with_value[0, 1]  # the final state's value: going up pays more
    # the objective: sum_k gamma^k r_k + gamma^H V(s_H)
    expected_up = -0.01 * sum(0.9**k for k in range(HORIZON)) + 0.9**HORIZON * HORIZON
    assert with_value[0, 0].item() == pytest.approx(expected_up, rel=1e-6)


def test_value_is_evaluated_at_the_predicted_final_state_and_zero_after_a_termination():
    policy = walk_policy(value=True)
    observations = th.tensor([[0.5], [-2.0]])
    plans = th.rand(2, 3, HORIZON, 1, generator=th.Generator().manual_seed(0)) * 2 - 1
    policy.score(observations, plans)
    final = (observations[:, None] + plans.sum(dim=2)).reshape(-1, 1)
    assert th.equal(policy.value_function.seen[-1], final)
    dead = walk_policy(value=True, alive=0.0).score(observations, plans)
    rewards_only = walk_policy(value=False).predictor.rollout(
        observations.repeat_interleave(3, 0), plans.reshape(6, HORIZON, 1), discount=0.9
    )
    assert th.allclose(dead.reshape(-1), rewards_only.returns[:, 0])


def test_untrained_value_is_not_used():
    policy = walk_policy(value=True)
    policy.value_function.ready = False
    observations, plans = th.zeros(1, 1), th.stack([UP, DOWN])[None]
    scores = policy.score(observations, plans)
    assert scores[0, 1] > scores[0, 0] and not policy.value_function.seen


def test_actor_plan_is_among_the_candidates_and_wins_where_it_is_best():
    policy = walk_policy(value=True, n_actor_plans=1)
    policy.planner.n_candidates = 1  # one random plan against the actor's (all +1, the optimum)
    for seed in range(5):
        policy.plan(th.zeros(3, 1), generator=th.Generator().manual_seed(seed))
        assert th.equal(policy.planner.last_choice.plans, UP[None].expand(3, -1, -1))


def test_actor_regularization_pulls_the_executed_action_to_the_actor():
    observations = th.zeros(1, 1)
    plans = th.stack([UP, -UP * 0.5, DOWN])[None]
    plans[0, 0, 0] = -1.0  # the best plan without the penalty starts away from the actor's +1
    free = walk_policy(value=True).score(observations, plans)
    penalised = walk_policy(value=True, actor_regularization=100.0).score(
        observations, plans, actor_actions=UP[0][None]
    )
    assert free.argmax() == 0 and penalised.argmax() == 1


def test_chunk_discount_discounts_a_constant_reward_exactly():
    gamma, horizon = 0.95, 23
    for plan_range in (1, 5, 10, 23):
        total = sum(
            chunk_discount(gamma, start, min(plan_range, horizon - start)) * min(plan_range, horizon - start)
            for start in range(0, horizon, plan_range)
        )
        assert total == pytest.approx((1 - gamma**horizon) / (1 - gamma), rel=1e-12)
    assert chunk_discount(1.0, 7, 5) == 1.0


def test_pcp_discounted_rollout_weights_each_chunk_by_its_discount():
    th.manual_seed(0)
    predictor = PlanConditionalPredictor(3, 2, plan_range=2, horizon=5)
    states, plans = th.randn(4, 3), th.rand(4, 5, 2) * 2 - 1
    plain = predictor.rollout(states, plans)
    discounted = predictor.rollout(states, plans, discount=0.8)
    chunks, expected, state = [(0, 2), (2, 2), (4, 1)], th.zeros(4), states
    for start, length in chunks:
        state, reward_sums, _ = predictor(state, plans[:, start : start + length])
        expected += chunk_discount(0.8, start, length) * reward_sums
    assert th.equal(plain.final_states, discounted.final_states)
    assert th.allclose(discounted.returns[:, 0], expected, atol=1e-6)


def chain_dataset(n_episodes: int = 8, length: int = 20) -> TrajectoryBuffer:
    """Episodes s_t = t / length, reward 1 per step, terminated after ``length`` steps."""
    buffer = TrajectoryBuffer(1, 1, validation_fraction=0.0)
    states = (np.arange(length + 1) / length)[:, None]
    for _ in range(n_episodes):
        buffer.add_episode(states, np.zeros((length, 1)), np.ones(length), terminated=True)
    return buffer


def test_dataset_replay_buffer_samples_the_real_transitions_of_d():
    buffer = chain_dataset()
    samples = DatasetReplayBuffer(buffer, "cpu", seed=0).sample(512)
    steps = np.round(samples.observations.numpy()[:, 0] * 20).astype(int)
    assert th.allclose(samples.next_observations, samples.observations + 1 / 20)
    assert th.equal(samples.rewards, th.ones(512, 1))
    # done only on the step into the terminal state
    assert np.array_equal(samples.dones.numpy()[:, 0], (steps == 19).astype(np.float32))


def test_td_learner_finds_the_discounted_return_of_a_chain():
    th.manual_seed(0)
    gamma, buffer = 0.9, chain_dataset()
    learner = TDValueLearner(1, "cpu", gamma=gamma, n_steps=5, learning_rate=3e-3, batch_size=64, tau=0.05, seed=0)
    value_class, kwargs = learner.value_function_spec()
    value = value_class(**kwargs)
    learner.attach(value)
    learner.set_buffer(buffer)
    learner.train(1500, configure(format_strings=[]))
    t = np.array([0, 5, 10, 15, 19])
    predicted = value.values(th.as_tensor(t / 20, dtype=th.float32)[:, None]).detach().numpy()
    expected = discounted_returns_to_go(np.ones(20), gamma)[t]
    assert np.allclose(predicted, expected, rtol=0.1), (predicted, expected)


def test_discounted_returns_to_go():
    assert np.allclose(discounted_returns_to_go(np.array([1.0, 2.0, 3.0]), 0.5), [2.75, 3.5, 3.0])


SMALL = dict(
    plan_range=2,
    horizon=4,
    n_candidates=8,
    n_elites=2,
    n_random_episodes=2,
    episodes_per_iteration=2,
    n_epochs=2,
    batch_size=32,
    value_learning_starts=20,
    value_updates_per_step=0.5,
    policy_kwargs=dict(net_arch=[16]),
)
LEARNER_KWARGS = {
    "sac": dict(batch_size=16, policy_kwargs=dict(net_arch=[16])),
    "td3": dict(batch_size=16, policy_kwargs=dict(net_arch=[16])),
    "td": dict(batch_size=16, n_steps=3, net_arch=[16]),
}


def trained(terminal_value: str, algorithm=PCPMPC, **kwargs) -> PCPMPC:
    settings = dict(SMALL, **kwargs)
    if algorithm is PETS:
        settings = {k: v for k, v in settings.items() if k not in ("plan_range", "batch_size")}
        settings.update(ensemble_size=2, n_particles=2)
    model = algorithm(
        "MlpPolicy",
        point_mass(),
        terminal_value=terminal_value,
        value_kwargs=LEARNER_KWARGS[terminal_value],
        seed=0,
        **settings,
    )
    return model.learn(200)


@pytest.mark.parametrize("terminal_value", ["sac", "td3", "td"])
def test_learned_value_is_trained_used_and_saved_with_everything_it_learned(terminal_value, tmp_path):
    model = trained(terminal_value)
    assert model.policy.uses_value and model._transitions_at_last_value_fit > 0
    assert model._seconds["value"] > 0  # the value's training time, logged as time/value_s
    model.save(tmp_path / "model")
    loaded = PCPMPC.load(tmp_path / "model")
    observations = np.random.default_rng(0).normal(size=(5, 2)).astype(np.float32)
    np.testing.assert_array_equal(
        model.predict(observations, deterministic=True)[0], loaded.predict(observations, deterministic=True)[0]
    )
    states = th.as_tensor(observations)
    assert th.equal(model.policy.value_function.values(states), loaded.policy.value_function.values(states))
    for name, saved in model.get_parameters().items():
        if name.startswith("value_learner"):  # the learner's optimizers (and SAC's entropy coefficient)
            assert str(saved) == str(loaded.get_parameters()[name])
    if terminal_value == "sac":
        assert th.equal(model.value_learner.model.log_ent_coef, loaded.value_learner.model.log_ent_coef)
    # the loaded learner counts on from the saved one's gradient steps (TD3's delayed actor updates keep their phase)
    n_updates = model.value_learner.n_updates
    assert n_updates > 0 and loaded.value_learner.n_updates == n_updates
    # the loaded model trains on, with D
    model.save_replay_buffer(tmp_path / "dataset")
    loaded.load_replay_buffer(tmp_path / "dataset")
    loaded.set_env(point_mass())
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.value_learner.n_updates > n_updates


@pytest.mark.parametrize("terminal_value", ["sac", "td"])
def test_policy_saved_alone_plans_with_its_value(terminal_value, tmp_path):
    model = trained(terminal_value)
    model.policy.save(tmp_path / "policy.pth")
    policy = type(model.policy).load(tmp_path / "policy.pth")
    observations = np.random.default_rng(1).normal(size=(3, 2)).astype(np.float32)
    assert policy.uses_value
    np.testing.assert_array_equal(
        model.predict(observations, deterministic=True)[0], policy.predict(observations, deterministic=True)[0]
    )


def test_actor_acts_alone_through_evaluate_policy():
    model = trained("td3")
    mean, _ = evaluate_policy(model.actor_model, point_mass(), n_eval_episodes=2)
    assert np.isfinite(mean)
    action, _ = model.actor_model.predict(np.zeros(2, np.float32), deterministic=True)
    assert model.action_space.contains(action)


def test_pets_plans_with_a_value_per_particle():
    model = trained("sac", algorithm=PETS)
    assert model.policy.uses_value
    assert model.value_errors() is None or np.isfinite(model.value_errors()["value_abs_error"])


def test_value_errors_compare_the_value_with_the_discounted_return():
    model = trained("td", validation_fraction=0.5)
    errors = model.value_errors()
    buffer, gamma = model.replay_buffer, model.policy.discount
    index = [i for i, held_out in enumerate(buffer.is_validation) if held_out][-5:]
    states = np.concatenate([buffer.episodes[i][0][:-1] for i in index])
    # point_mass's episodes are truncated after 20 steps: with gamma=0.99 no return-to-go is exact to 1%
    assert errors is None
    model.replay_buffer.terminated = [True] * len(buffer)  # as if they had terminated: every step counts
    errors = model.value_errors()
    returns = np.concatenate([discounted_returns_to_go(buffer.episodes[i][2], gamma) for i in index])
    values = model.policy.value_function.values(th.as_tensor(states)).detach().numpy()
    assert errors["value_abs_error"] == pytest.approx(np.abs(values - returns).mean(), rel=1e-5)
    assert errors["value_return"] == pytest.approx(returns.mean(), rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(terminal_value="ppo"), "terminal_value must be None or one of"),
        (dict(value_kwargs=dict(gamma=0.9)), "value_kwargs"),
        (dict(terminal_value="td", n_actor_plans=1), "n_actor_plans"),
        (dict(terminal_value="td", actor_regularization=0.5), "actor_regularization"),
        (dict(terminal_value="sac", value_kwargs=dict(buffer_size=10)), "value_learning_starts"),
        (dict(terminal_value="td", value_kwargs=dict(n_step=3)), "value_kwargs"),
        (dict(terminal_value="td", value_kwargs=dict(gamma=1.5)), "gamma"),
        (dict(terminal_value="sac", value_updates_per_step=-1), "value_updates_per_step"),
        (dict(terminal_value="sac", value_learning_starts=1.5), "value_learning_starts"),
        (dict(terminal_value="sac", predictor="mujoco"), "needs a learned predictor"),
    ],
)
def test_bad_value_settings_raise_naming_the_parameter(kwargs, message):
    env = "InvertedPendulum-v5" if kwargs.get("predictor") == "mujoco" else point_mass()
    with pytest.raises(ValueError, match=message):
        PCPMPC("MlpPolicy", env, **kwargs)
