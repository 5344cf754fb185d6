"""The ground-truth model: exact against env.step, usable as an SB3 policy, and the horizon sweep's resumability."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.evaluation import UniformRandomPolicy
from sb3_mbrl.common.simulator import (
    MujocoSimulator,
    PhysicsStateObservation,
    SimulationStability,
    get_physics_state,
)
from sb3_mbrl.experiments import horizon_sweep

GT_TINY = dict(
    predictor="mujoco", horizon=8, n_candidates=16, n_elites=4, policy_kwargs=dict(predictor_kwargs=dict(n_threads=2))
)


def env_trajectory(env_id: str, n_warmup: int = 15, n_steps: int = 40, seed: int = 0):
    """A start state mid-episode, actions from there, and what env.step made of them (up to a termination)."""
    env = PhysicsStateObservation(gym.make(env_id))
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    observation, _ = env.reset(seed=seed)
    for _ in range(n_warmup):
        observation, *_ = env.step(rng.uniform(low, high).astype(np.float32))
    actions = rng.uniform(low, high, size=(n_steps, low.size)).astype(np.float32)  # float32, as SB3 passes them
    states, rewards, terminations = [], [], []
    for action in actions:
        next_observation, reward, terminated, _, _ = env.step(action)
        states.append(next_observation)
        rewards.append(reward)
        terminations.append(terminated)
        if terminated:
            break
    size = MujocoSimulator(env_id, replay=True).state_size
    return observation[-size:], actions, np.array(states)[:, -size:], np.array(rewards), np.array(terminations)


@pytest.mark.parametrize(
    "env_id, fast",
    [("Swimmer-v5", True), ("HalfCheetah-v5", True), ("Hopper-v5", True), ("Reacher-v5", False), ("Ant-v5", False)],
)
def test_simulator_matches_env_step(env_id, fast):
    start, actions, env_states, env_rewards, env_terminations = env_trajectory(env_id)
    simulator = MujocoSimulator(env_id, n_threads=2)
    assert simulator.fast == fast  # Reacher and Ant reward what the state does not hold: the slow path
    physics, rewards, terminations = simulator.simulate(start[None], actions[None])
    n = len(env_rewards)
    np.testing.assert_allclose(physics[0, :n], env_states[:, : simulator.n_physics], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rewards[0, :n], env_rewards, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(terminations[0, :n], env_terminations)


def test_hopper_termination_is_found_and_counted():
    start, actions, _, env_rewards, env_terminations = env_trajectory("Hopper-v5", n_steps=200)
    assert env_terminations[-1], "the random actions must make the hopper fall for this test to mean anything"
    simulator = MujocoSimulator("Hopper-v5", n_threads=2)
    _, _, terminations = simulator.simulate(start[None], actions[None])
    assert np.flatnonzero(terminations[0])[0] == len(env_rewards) - 1
    # the objective sums the rewards up to and including the terminating step, nothing after it
    np.testing.assert_allclose(simulator.rollout(start[None], actions[None])[1], [env_rewards.sum()], atol=1e-9)


def test_fast_path_equals_env_replay_on_a_batch():
    start, actions, *_ = env_trajectory("HalfCheetah-v5")
    batch = np.random.default_rng(1).uniform(-1, 1, size=(6, *actions.shape)).astype(np.float32)
    starts = np.repeat(start[None], len(batch), axis=0)
    fast = MujocoSimulator("HalfCheetah-v5", n_threads=2).simulate(starts, batch)
    replay = MujocoSimulator("HalfCheetah-v5", replay=True).simulate(starts, batch)
    for fast_part, replay_part in zip(fast, replay):
        np.testing.assert_allclose(fast_part, replay_part, rtol=0, atol=1e-9)


def test_ground_truth_mpc_beats_random_on_a_short_halfcheetah_episode():
    env = gym.make("HalfCheetah-v5", max_episode_steps=60)
    model = PCPMPC(env, **{**GT_TINY, "n_candidates": 32, "horizon": 10}, seed=0)  # no learn(): the model is exact
    planner_returns, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=1, deterministic=True)
    random_env = Monitor(gym.make("HalfCheetah-v5", max_episode_steps=60))
    random_returns, _ = evaluate_policy(UniformRandomPolicy(env.action_space, seed=0), random_env, n_eval_episodes=5)
    assert planner_returns > random_returns + 40, (planner_returns, random_returns)


def test_works_with_a_vec_env_of_several_envs_and_learns_without_fitting():
    vec_env = make_vec_env("Swimmer-v5", n_envs=2, wrapper_class=PhysicsStateObservation, env_kwargs={})
    model = PCPMPC(vec_env, **GT_TINY, seed=0)
    actions, state = model.predict(vec_env.reset(), deterministic=True)
    assert actions.shape == (2, 2) and state.shape == (2, 4, 8, 2)
    model.learn(total_timesteps=40)
    assert model.num_timesteps == 40 and model._n_updates == 0  # nothing to fit, no random episodes
    assert model.replay_buffer.n_episodes_added == 2  # the two unfinished planner episodes, closed by learn()


def test_planning_action_noise_acts_inside_the_planner_only():
    env = gym.make("HalfCheetah-v5", max_episode_steps=20)
    noisy = PCPMPC(env, **GT_TINY, planning_action_noise=0.3, seed=0)
    clean = PCPMPC(gym.make("HalfCheetah-v5"), **GT_TINY, seed=0)
    observation = th.as_tensor(noisy.get_env().reset(), dtype=th.float64)
    plans = noisy.policy.planner.sampler.sample(1, 16, 8, generator=th.Generator().manual_seed(0))
    noise_seed = th.Generator().manual_seed(1)
    assert not th.equal(noisy.policy.score(observation, plans, noise_seed), clean.policy.score(observation, plans))
    # the action sent to the env is the first action of the best (noise-free) plan the planner kept
    action, elites = noisy.predict(observation.numpy(), deterministic=True)
    expected = noisy.policy.scale_action(th.as_tensor(elites[:, 0, 0])).numpy()
    np.testing.assert_array_equal(action, expected)
    assert np.all(np.abs(elites) <= 1.0)


def test_save_load_reproduces_actions(tmp_path):
    model = PCPMPC(gym.make("Swimmer-v5"), **GT_TINY, seed=0)
    observation = model.get_env().reset()
    action, _ = model.predict(observation, deterministic=True)
    model.save(tmp_path / "gt")
    loaded = PCPMPC.load(tmp_path / "gt")
    np.testing.assert_array_equal(loaded.predict(observation, deterministic=True)[0], action)


def test_non_mujoco_env_gets_a_clear_error():
    with pytest.raises(ValueError, match=r"predictor='mujoco' .* needs a Gymnasium MuJoCo env .* got Pendulum-v1"):
        PCPMPC("Pendulum-v1", predictor="mujoco")
    with pytest.raises(ValueError, match="wrapper_class=sb3_mbrl.common.simulator.PhysicsStateObservation"):
        PCPMPC(make_vec_env("Swimmer-v5", n_envs=1), predictor="mujoco")


def test_sweep_writes_cells_and_skips_finished_ones(tmp_path, monkeypatch):
    argv = ["--env", "Swimmer-v5", "--horizons", "3", "5", "--episode-steps", "4", "--n-candidates", "8"]
    argv += ["--n-elites", "2", "--threads", "1", "--out", str(tmp_path)]
    real_run_cell = horizon_sweep.run_cell

    def interrupted_at_second_cell(config, *args, **kwargs):
        if config["horizon"] == 5:
            raise KeyboardInterrupt
        return real_run_cell(config, *args, **kwargs)

    monkeypatch.setattr(horizon_sweep, "run_cell", interrupted_at_second_cell)
    with pytest.raises(KeyboardInterrupt):
        horizon_sweep.main(argv)
    (finished,) = (tmp_path / "cells").glob("*.json")  # the interrupted run kept the cell it finished
    assert json.loads(finished.read_text())["horizon"] == 3
    ran = []
    monkeypatch.setattr(
        horizon_sweep, "run_cell", lambda config, *a, **k: ran.append(config) or real_run_cell(config, *a, **k)
    )
    cells = horizon_sweep.main(argv)
    assert [config["horizon"] for config in ran] == [5]  # H=3 was skipped
    assert sorted(cell["horizon"] for cell in cells) == [3, 5]
    assert (tmp_path / "Swimmer-v5.csv").read_text().count("\n") == 3 and (tmp_path / "Swimmer-v5.png").exists()


@pytest.mark.parametrize("env_id, planner", [("Swimmer-v5", "icem"), ("Ant-v5", "cem")])
def test_an_interrupted_cell_goes_on_from_its_partial_episode_step_for_step(tmp_path, env_id, planner):
    # Ant's reward reads body positions derived from qpos (get_body_com): restored with the simulation's state
    config = {
        **horizon_sweep.CELL_DEFAULTS,
        "env": env_id,
        "planner": planner,
        "horizon": 4,
        "seed": 3,
        "episode_steps": 25,
        "n_candidates": 8,
        "n_elites": 2,
        "cem_iterations": 2,
        "objective": "reward",
        "planning_action_noise": 0.1,
        "planner_settings": {"noise_beta": 2.0} if planner == "icem" else {},
    }
    whole = horizon_sweep.run_cell(config, threads=1)

    class KilledAfter:  # a progress bar whose job is killed after 13 steps
        steps = 0

        def update(self, n):
            self.steps += n
            if self.steps == 13:
                raise KeyboardInterrupt

        def set_postfix(self, *args, **kwargs):
            pass

    partial = tmp_path / "partial.pkl"
    with pytest.raises(KeyboardInterrupt):
        horizon_sweep.run_cell(config, threads=1, step_bar=KilledAfter(), partial=partial, save_every=5)

    class Recording(KilledAfter):
        updates: list[int] = []

        def update(self, n):
            self.updates.append(n)

    bar = Recording()
    resumed = horizon_sweep.run_cell(config, threads=1, step_bar=bar, partial=partial, save_every=5)
    assert bar.updates == [10] + [1] * 15  # it went on from the episode kept at step 10, not from the start
    for key in ("return", "steps", "terminated", "max_abs_root_angle", "unstable_step", "stable_return"):
        assert resumed[key] == whole[key], key
    assert resumed["steps"] == 25


def test_x_progress_objective_is_the_root_x_displacement():
    start, actions, env_states, _, _ = env_trajectory("Swimmer-v5")
    model = PCPMPC(gym.make("Swimmer-v5"), **GT_TINY, objective="x_progress")  # x is qpos[0]: no x_index needed
    plans = th.as_tensor(actions[None], dtype=th.float32)  # Swimmer's actions are in [-1, 1] already
    score = model.policy.score(th.as_tensor(start[None]), plans[None])  # the physics state is the observation's end
    np.testing.assert_allclose(score.numpy(), [[env_states[-1, 1] - start[1]]], atol=1e-6)  # state: time, then qpos


def test_sweep_compares_planners_at_equal_budgets(tmp_path):
    argv = ["--env", "Swimmer-v5", "--horizons", "4", "--episode-steps", "3", "--planner", "icem", "random_shooting"]
    argv += ["--budgets", "40", "60", "--threads", "1", "--out", str(tmp_path), "--noise-beta", "1.5"]
    cells = horizon_sweep.main(argv)
    # each budget sets N to the largest that fits: iCEM N=13 scores 13 + 10 + 10 fresh (at least 2K), 2 kept x 3
    # rounds and the mean plan: 40
    budgets = sorted((cell["planner"], cell["evaluations_per_step"], cell["n_candidates"]) for cell in cells)
    assert budgets == [("icem", 40, 13), ("icem", 60, 22), ("random_shooting", 40, 40), ("random_shooting", 60, 60)]
    assert {cell["planner_settings"].get("noise_beta") for cell in cells} == {1.5, None}
    header = (tmp_path / "Swimmer-v5.csv").read_text().splitlines()[0].split(",")
    assert "planner" in header and "evaluations_per_step" in header
    assert (tmp_path / "Swimmer-v5_budget.png").exists()
    assert horizon_sweep.main(argv) == cells  # all four reused
    assert horizon_sweep.main([*argv, "--seeds", "0", "1", "--report"]) == cells  # seed 1 not run
    with pytest.raises(SystemExit, match="icem with K=5 and 3 rounds scores at least 37 plans per step"):
        horizon_sweep.main(argv[:-7] + ["--budgets", "24", "--out", str(tmp_path)])


def test_flip_penalty_counts_the_steps_turned_over():
    simulator = MujocoSimulator("HalfCheetah-v5", n_threads=1)
    penalised = MujocoSimulator("HalfCheetah-v5", n_threads=1, flip_penalty=10.0)
    env = gym.make("HalfCheetah-v5")
    env.reset(seed=0)
    upright = get_physics_state(env.unwrapped.model, env.unwrapped.data)
    upside_down = upright.copy()
    upside_down[1 + 2] = np.pi  # root pitch: on its back
    states = np.stack([upright, upside_down])
    actions = np.zeros((2, 6, 6))
    _, plain = simulator.rollout(states, actions)
    _, returns = penalised.rollout(states, actions)
    physics, _, _ = simulator.simulate(states, actions)
    flipped = (np.abs(physics[..., 3]) > np.pi / 2).sum(axis=1)
    assert flipped.tolist() == [0, 6]
    np.testing.assert_allclose(returns, plain - 10.0 * flipped)
    with pytest.raises(ValueError, match="flip_penalty needs an env whose qpos\\[2\\] is the root's pitch"):
        MujocoSimulator("Swimmer-v5", n_threads=1, flip_penalty=1.0)
    for sim in (simulator, penalised):
        sim.close()


def test_simulation_stability_flags_the_step_that_breaks_the_simulator():
    env = SimulationStability(gym.make("HalfCheetah-v5"))
    env.reset(seed=0)
    assert not env.step(env.action_space.sample())[4]["simulation_unstable"]
    env.unwrapped.data.qvel[:] = 1e12  # MuJoCo warns (bad qvel) and resets the simulation during the next step
    assert env.step(env.action_space.sample())[4]["simulation_unstable"]
    assert not env.step(env.action_space.sample())[4]["simulation_unstable"]  # the reset simulation runs on
    env.reset(seed=1)
    assert not env.step(env.action_space.sample())[4]["simulation_unstable"]


def test_sweep_draws_cells_of_other_planner_settings_as_their_own_lines():
    icem = {"env": "Swimmer-v5", "planner": "icem", "evaluations_per_step": 599, "unstable_step": None}
    settings = {"noise_beta": 2.0, "init_std": 0.5}
    cells = [
        {**icem, "horizon": 200, "return": 154.8, "planner_settings": settings},
        {**icem, "horizon": 150, "return": 170.0, "planner_settings": {**settings, "init_std": 1.0}},
        {**icem, "horizon": 200, "return": 180.0, "planner_settings": {**settings, "init_std": 1.0}},
        {**icem, "planner": "cem", "horizon": 200, "return": 150.0, "planner_settings": {}},
    ]
    summary = horizon_sweep.summarize(cells)["Swimmer-v5"]
    assert summary == {  # never the mean of init_std 0.5 and 1.0 at H=200
        "cem, 599 evals/step": {200: (150.0, 150.0, 150.0)},
        "icem, 599 evals/step, init_std=0.5": {200: (154.8, 154.8, 154.8)},
        "icem, 599 evals/step, init_std=1.0": {150: (170.0, 170.0, 170.0), 200: (180.0, 180.0, 180.0)},
    }
    same = [cell for cell in cells if cell["planner_settings"].get("init_std") == 1.0]
    assert list(horizon_sweep.summarize(same)["Swimmer-v5"]) == ["icem, 599 evals/step"]


def test_sweep_leaves_out_cells_whose_simulation_went_unstable(tmp_path):
    argv = ["--env", "Swimmer-v5", "--horizons", "4", "--episode-steps", "3", "--threads", "1", "--out", str(tmp_path)]
    (cell,) = horizon_sweep.main(argv)
    assert cell["unstable_step"] is None and cell["stable_return"] == cell["return"]
    # a cell that broke the simulator at step 2 (as iCEM at 4x the budget did on HalfCheetah): marked, left out
    broken = {**cell, "horizon": 5, "return": 2.9e6, "unstable_step": 2, "stable_return": 1.5}
    summary = horizon_sweep.summarize([cell, broken])["Swimmer-v5"]
    assert [list(by_h) for by_h in summary.values()] == [[4]]
    horizon_sweep.write_csv([cell, broken], tmp_path / "both.csv")
    rows = (tmp_path / "both.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert [row.split(",")[header.index("unstable_step")] for row in rows[1:]] == ["", "2"]
    horizon_sweep.plot([cell, broken], tmp_path / "both.png", "title")
    assert (tmp_path / "both.png").exists()
