import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.planners import PLANNERS, CEMPlanner, ICEMPlanner, RandomShootingPlanner, colored_noise
from sb3_mbrl.common.simulator import PhysicsStateObservation
from tests.conftest import TINY, short_swimmer


def quadratic_score(target: th.Tensor):
    """score = -||plan - target||^2, maximal (0) at the target plan."""
    return lambda plans: -((plans - target) ** 2).sum(dim=(-2, -1))


def test_cem_reaches_optimum_and_beats_random_sampling():
    """Paper settings (N=50, K=5) on quadratics with a known optimum, over 20 seeds."""
    n_candidates, n_elites = 50, 5
    errors, random_errors, three_round_wins = [], [], 0
    for seed in range(20):
        th.manual_seed(seed)
        # a 2-D problem, many rounds: CEM converges onto the optimum
        target = th.empty(1, 1, 1, 2).uniform_(-0.8, 0.8)
        planner = CEMPlanner(1, 2, n_candidates, n_elites, n_iterations=20)
        first_action, _ = planner.optimize(quadratic_score(target), n_envs=1)
        errors.append((first_action - target[0, 0]).abs().max().item())
        samples = planner.sampler.sample(1, n_candidates * 20, 1)  # random sampling with the same budget
        best = samples[0, quadratic_score(target)(samples)[0].argmax()]
        random_errors.append((best - target[0, 0]).abs().max().item())
        # a 12-D plan, the paper's 3 rounds: the best plan beats the best of as many random plans
        target = th.empty(1, 1, 6, 2).uniform_(-0.8, 0.8)
        planner = CEMPlanner(6, 2, n_candidates, n_elites, n_iterations=3)
        _, elites = planner.optimize(quadratic_score(target), n_envs=1)
        random_best = quadratic_score(target)(planner.sampler.sample(1, 3 * n_candidates, 6)).max()
        three_round_wins += bool(quadratic_score(target)(elites[:, :1]).item() > random_best)
    assert np.median(errors) < 1e-3
    assert np.median(random_errors) > 10 * np.median(errors)
    assert three_round_wins >= 18


def test_cem_solves_independent_problems_per_env():
    th.manual_seed(1)
    targets = th.tensor([[-0.5], [0.6]]).reshape(2, 1, 1, 1).expand(2, 1, 4, 1)
    planner = CEMPlanner(horizon=4, act_dim=1, n_candidates=40, n_elites=4, n_iterations=20)
    first_action, _ = planner.optimize(quadratic_score(targets), n_envs=2)
    assert th.allclose(first_action, th.tensor([[-0.5], [0.6]]), atol=0.03)


def test_warm_start_seeds_the_first_round():
    th.manual_seed(2)
    horizon = 8
    optimum = th.linspace(-0.9, 0.9, horizon + 1).reshape(1, 1, horizon + 1, 1)
    planner = CEMPlanner(horizon, act_dim=1, n_candidates=10, n_elites=2, n_iterations=1)
    score = quadratic_score(optimum[:, :, 1:])
    # the previous timestep's elites contain the optimum one step earlier; shifting it gives the optimum now
    previous = th.cat([optimum[:, :, :horizon], th.zeros(1, 1, horizon, 1)], dim=1)
    shifted = planner.shift(previous)
    assert th.equal(shifted[:, 0, :-1], optimum[:, 0, 1:horizon])
    _, elites = planner.optimize(score, 1, warm_start=shifted)
    assert th.allclose(elites[0, 0, :-1], optimum[0, 0, 1:horizon])
    _, cold = planner.optimize(score, 1, warm_start=shifted, warm_start_mask=th.tensor([False]))
    assert score(cold[:, :1]).item() < score(elites[:, :1]).item()


def test_candidates_respect_bounds_and_are_correlated_as_in_c():
    th.manual_seed(3)
    std = 0.2
    planner = CEMPlanner(horizon=50, act_dim=3, n_candidates=20, n_elites=5, candidate_std=std)
    plans = planner.sampler.sample(n_envs=4, n_plans=500, horizon=50)
    assert plans.shape == (4, 500, 50, 3)
    assert plans.min() >= -1.0 and plans.max() <= 1.0
    first = plans[:, :, 0].flatten()
    assert abs(first.mean().item()) < 0.03 and abs(first.var().item() - 1 / 3) < 0.02  # U(-1, 1)
    steps = plans[:, :, 1:] - plans[:, :, :-1]
    interior = (plans[:, :, 1:].abs() < 1.0) & (plans[:, :, :-1].abs() < 1.0)
    assert abs(steps[interior].std().item() - std) < 0.01  # a_{t+1} ~ N(a_t, 0.2) away from the bounds
    assert abs(steps[interior].mean().item()) < 0.01
    lag1 = np.corrcoef(plans[:, :, 1:].flatten().numpy(), plans[:, :, :-1].flatten().numpy())[0, 1]
    assert lag1 > 0.9
    # refitted candidates stay in bounds too
    _, elites = planner.optimize(lambda p: p.sum(dim=(-2, -1)) * 100.0, n_envs=2)
    assert elites.min() >= -1.0 and elites.max() <= 1.0


def test_icem_and_random_shooting_find_the_optimum():
    """A ramp over 4 steps (both of iCEM's noise exponents) and a 1-step optimum that random shooting hits."""
    errors, rs_errors = [], []
    for seed in range(10):
        th.manual_seed(seed)
        target = th.linspace(-0.6, 0.6, 4).reshape(1, 1, 4, 1) * th.empty(1).uniform_(-1, 1)
        for beta in (0.25, 2.0):
            planner = ICEMPlanner(4, 1, n_candidates=100, n_elites=10, n_iterations=20, noise_beta=beta)
            first_action, state = planner.optimize(quadratic_score(target), n_envs=1)
            errors.append((state[:, 1] - target[:, 0]).abs().max().item())  # the best elite, every step
            assert th.equal(state[:, 1, 0], first_action)
        point = th.empty(1, 1, 1, 2).uniform_(-0.8, 0.8)
        action, best = RandomShootingPlanner(1, 2, n_candidates=2000).optimize(quadratic_score(point), n_envs=1)
        rs_errors.append((action - point[0, 0]).abs().max().item())
        assert th.equal(best[:, 0, 0], action)
    assert np.median(errors) < 1e-3 and max(errors) < 0.01
    assert np.median(rs_errors) < 0.05


def test_icem_beats_cem_on_a_smooth_plan_at_the_same_budget():
    """A long plan whose optimum is a slow sine: colored noise (beta 2) searches the smooth plans CEM's C rarely
    draws."""
    horizon, wins = 40, 0
    target = 0.8 * th.sin(th.linspace(0, 2 * th.pi, horizon)).reshape(1, 1, horizon, 1)
    score = quadratic_score(target)
    for seed in range(10):
        th.manual_seed(seed)
        cem = CEMPlanner(horizon, 1, n_candidates=50, n_elites=5, n_iterations=3)
        icem = ICEMPlanner(horizon, 1, n_candidates=50, n_elites=5, n_iterations=3, noise_beta=2.0)
        assert icem.evaluations_per_step <= cem.evaluations_per_step
        cem_best = score(cem.optimize(score, 1)[1][:, :1]).item()
        icem_best = score(icem.optimize(score, 1)[1][:, 1:2]).item()
        wins += icem_best > cem_best
    assert wins >= 8


@pytest.mark.parametrize("beta", [0.25, 1.0, 2.0, 3.0])
def test_colored_noise_has_the_requested_spectrum_slope(beta):
    generator = th.Generator().manual_seed(0)
    noise = colored_noise(beta, (4000, 128), generator)
    assert noise.shape == (4000, 128) and abs(noise.mean().item()) < 0.1 * max(1.0, noise.std().item())
    power = th.fft.rfft(noise).abs().square().mean(dim=0)[1:-1]  # periodogram, DC and Nyquist left out
    frequencies = th.fft.rfftfreq(128)[1:-1]
    slope = np.polyfit(np.log(frequencies.numpy()), np.log(power.numpy()), 1)[0]
    assert abs(slope + beta) < 0.1
    # reproducible from the generator
    again = colored_noise(beta, (4000, 128), th.Generator().manual_seed(0))
    assert th.equal(noise, again)


def test_budget_is_the_number_of_plans_scored():
    for planner in (
        CEMPlanner(6, 2, n_candidates=30, n_elites=4, n_iterations=4),
        ICEMPlanner(6, 2, n_candidates=30, n_elites=4, n_iterations=4),
        RandomShootingPlanner(6, 2, n_candidates=30, keep_best=True),
    ):
        scored = []

        def score(plans):
            scored.append(plans.shape[1])
            assert plans.shape[0] == 3 and plans.shape[2:] == (6, 2)
            assert plans.min() >= -1.0 and plans.max() <= 1.0
            return -plans.square().sum(dim=(-2, -1))

        _, state = planner.optimize(score, n_envs=3)
        assert sum(scored) == planner.evaluations_per_step, type(planner).__name__
        scored.clear()  # a warm start (half of the envs) does not change the count
        planner.optimize(score, 3, warm_start=planner.shift(state), warm_start_mask=th.tensor([True, False, True]))
        assert sum(scored) == planner.evaluations_per_step, type(planner).__name__


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_warm_start_and_shift_keep_shapes(name):
    planner = PLANNERS[name](horizon=7, act_dim=3)
    score = quadratic_score(th.full((1, 1, 7, 3), 0.3))
    _, state = planner.optimize(score, n_envs=2)
    assert state.shape == planner.warm_start_shape(2)
    shifted = planner.shift(state)
    assert shifted.shape == state.shape and th.equal(shifted[..., :-1, :], state[..., 1:, :])
    action, state = planner.optimize(score, 2, warm_start=shifted, warm_start_mask=th.tensor([True, False]))
    assert action.shape == (2, 3) and state.shape == planner.warm_start_shape(2)


def test_icem_warm_start_carries_its_mean_and_elites():
    horizon = 8
    optimum = th.linspace(-0.9, 0.9, horizon + 1).reshape(1, 1, horizon + 1, 1)

    # scored on the steps the previous timestep planned (the shifted plans' last step is a fresh draw): the carried
    # elite scores 0, the maximum, and no sampled plan can reach it, whatever the draws
    def score(plans):
        return quadratic_score(optimum[:, :, 1:horizon])(plans[:, :, :-1])

    planner = ICEMPlanner(horizon, 1, n_candidates=10, n_elites=4, n_iterations=1)
    # the previous timestep's best elite is the optimum one step earlier: shifted, it is the optimum now
    previous = th.cat([th.zeros(1, 1, horizon, 1), optimum[:, :, :horizon].expand(1, 4, horizon, 1)], dim=1)
    shifted = planner.shift(previous, th.Generator().manual_seed(0))
    assert th.equal(shifted[:, 0, -1], th.zeros(1, 1))  # the mean plan's new last step is 0
    for seed in range(5):
        action, _ = planner.optimize(score, 1, warm_start=shifted, generator=th.Generator().manual_seed(seed))
        assert th.equal(action, optimum[:, 0, 1])  # (n_envs, act_dim)
        cold_start = dict(warm_start=shifted, warm_start_mask=th.tensor([False]))
        cold, _ = planner.optimize(score, 1, **cold_start, generator=th.Generator().manual_seed(seed))
        assert not th.allclose(cold, optimum[0, 0, 1])


@pytest.mark.parametrize("name", ["icem", "random_shooting"])
def test_planners_plan_and_learn_with_both_predictors(name):
    """Each planner drives the learned PCP (learn, 2 envs) and the simulator; deterministic predict repeats."""
    tiny = {key: value for key, value in TINY.items() if name != "random_shooting" or key != "n_elites"}
    env = make_vec_env(short_swimmer, n_envs=2, seed=0)
    model = PCPMPC(env, planner=name, seed=0, **tiny)
    model.learn(total_timesteps=700)
    assert model.num_timesteps >= 700 and model.planner.__class__ is PLANNERS[name]
    obs = env.reset()
    actions, state = model.predict(obs, deterministic=True)
    assert actions.shape == (2, 2) and state.shape == model.planner.warm_start_shape(2)
    again, _ = model.predict(obs, state=state, episode_start=np.array([False, True]), deterministic=True)
    repeat, _ = model.predict(obs, state=state, episode_start=np.array([False, True]), deterministic=True)
    np.testing.assert_array_equal(again, repeat)
    simulated = PCPMPC(
        PhysicsStateObservation(gym.make("Swimmer-v5", max_episode_steps=5)),
        predictor="mujoco",
        planner=name,
        horizon=5,
        n_candidates=12,
        seed=0,
        policy_kwargs={"predictor_kwargs": {"n_threads": 1}},
    )
    obs = simulated.get_env().reset()
    action, state = simulated.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, simulated.predict(obs, deterministic=True)[0])
    simulated.learn(total_timesteps=10)
    assert simulated.num_timesteps == 10


def test_planner_settings_are_checked():
    with pytest.raises(ValueError, match="cem_iterations=5 is not a setting of planner RandomShootingPlanner"):
        PCPMPC(short_swimmer(), planner="random_shooting", cem_iterations=5)
    with pytest.raises(ValueError, match="noise_beta must be >= 0.0, got -1"):
        PCPMPC(short_swimmer(), planner="icem", policy_kwargs={"planner_kwargs": {"noise_beta": -1.0}})
    with pytest.raises(ValueError, match="population_decay must be >= 1.0"):
        ICEMPlanner(5, 1, population_decay=0.5)
    with pytest.raises(ValueError, match="candidate_distribution must be 'uniform' or 'correlated'"):
        RandomShootingPlanner(5, 1, candidate_distribution="gaussian")
