"""Cross-entropy-method planner (paper 2.3.1), ignorant of what the model is."""

from collections.abc import Callable

import torch as th

# score(plans (n_envs, n_candidates, horizon, act_dim)) -> (n_envs, n_candidates), higher is better
ScoreFn = Callable[[th.Tensor], th.Tensor]


class CEMPlanner:
    """
    CEM over plans in [-1, 1]^(horizon x act_dim), batched over envs and candidates.

    Round 1 scores N candidates: the K shifted elites of the previous timestep (warm start, where available) and
    fresh plans from the correlated distribution C (a_0 ~ U(-1, 1), a_{t+1} = clip(N(a_t, candidate_std), -1, 1)).
    Each further round keeps the K best and resamples N - K from a Gaussian with the elites' per-step,
    per-dimension mean and std. The first action of the best plan of the last round is returned, with the K elites.

    :param horizon: H, plan length
    :param act_dim: size of an action
    :param n_candidates: N, plans scored per round (paper 50)
    :param n_elites: K, plans kept per round (paper 5)
    :param n_iterations: scoring rounds per timestep (paper 3)
    :param candidate_std: step std of the correlated distribution C (paper 0.2)
    """

    def __init__(
        self,
        horizon: int,
        act_dim: int,
        n_candidates: int = 50,
        n_elites: int = 5,
        n_iterations: int = 3,
        candidate_std: float = 0.2,
    ):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if not 1 <= n_elites <= n_candidates:
            raise ValueError(f"n_elites must be in [1, n_candidates={n_candidates}], got {n_elites}")
        if n_iterations < 1:
            raise ValueError(f"cem_iterations must be >= 1, got {n_iterations}")
        if candidate_std < 0:
            raise ValueError(f"candidate_std must be >= 0, got {candidate_std}")
        self.horizon = horizon
        self.act_dim = act_dim
        self.n_candidates = n_candidates
        self.n_elites = n_elites
        self.n_iterations = n_iterations
        self.candidate_std = candidate_std

    def _random_walk(self, start: th.Tensor, n_steps: int, generator: th.Generator | None) -> th.Tensor:
        """
        Continue the clipped Gaussian random walk of C from ``start`` ``(..., act_dim)``.

        :return: the next ``n_steps`` actions, ``(..., n_steps, act_dim)``
        """
        # time first, so that each step of the (sequential) clipped walk is one contiguous slice
        steps = th.randn(n_steps, *start.shape, generator=generator, device=start.device).mul_(self.candidate_std)
        previous = start
        for step in steps.unbind(0):
            previous = step.add_(previous).clamp_(-1.0, 1.0)
        return steps.movedim(0, -2)

    def sample_candidates(
        self, n_envs: int, n_plans: int, device: th.device | str = "cpu", generator: th.Generator | None = None
    ) -> th.Tensor:
        """Plans from C, ``(n_envs, n_plans, horizon, act_dim)``."""
        first = th.rand(n_envs, n_plans, self.act_dim, generator=generator, device=device).mul_(2.0).sub_(1.0)
        if self.horizon == 1:
            return first[:, :, None]
        return th.cat([first[:, :, None], self._random_walk(first, self.horizon - 1, generator)], dim=2)

    def shift(self, plans: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """Drop each plan's first action and append one more step of C, ``(..., horizon, act_dim)``."""
        return th.cat([plans[..., 1:, :], self._random_walk(plans[..., -1, :], 1, generator)], dim=-2)

    def plan(
        self,
        score_fn: ScoreFn,
        n_envs: int,
        device: th.device | str = "cpu",
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        :param score_fn: batched objective of plans ``(n_envs, n, horizon, act_dim)`` -> ``(n_envs, n)``
        :param n_envs: number of independent problems
        :param warm_start: plans seeding round 1 (already shifted), ``(n_envs, n_elites, horizon, act_dim)``
        :param warm_start_mask: which envs use ``warm_start``, ``(n_envs,)`` bool; default: all
        :return: first action of the best plan ``(n_envs, act_dim)`` and the elites of the last round, best first,
            ``(n_envs, n_elites, horizon, act_dim)``
        """
        plans = self.sample_candidates(n_envs, self.n_candidates, device, generator)
        if warm_start is not None:
            seeded = plans[:, : self.n_elites]
            if warm_start_mask is not None:
                warm_start = th.where(warm_start_mask[:, None, None, None], warm_start, seeded)
            plans = th.cat([warm_start, plans[:, self.n_elites :]], dim=1)
        elites = self._elites(score_fn, plans)
        for _ in range(self.n_iterations - 1):
            # keep the K best, resample N - K from N(mean, std) of the elites, per step and action dimension
            mean = elites.mean(dim=1, keepdim=True)
            std = elites.std(dim=1, keepdim=True, correction=0)
            noise = th.randn(
                n_envs,
                self.n_candidates - self.n_elites,
                self.horizon,
                self.act_dim,
                generator=generator,
                device=plans.device,
            )
            elites = self._elites(score_fn, th.cat([elites, (mean + std * noise).clamp_(-1.0, 1.0)], dim=1))
        return elites[:, 0, 0], elites

    def _elites(self, score_fn: ScoreFn, plans: th.Tensor) -> th.Tensor:
        """The ``n_elites`` best plans of each env, best first, ``(n_envs, n_elites, horizon, act_dim)``."""
        scores = th.nan_to_num(score_fn(plans), nan=-th.inf)
        elite_index = th.topk(scores, self.n_elites, dim=1).indices
        return th.take_along_dim(plans, elite_index[:, :, None, None], dim=1)
