import numpy as np
import torch as th

from sb3_mbrl.common.planners import CEMPlanner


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
