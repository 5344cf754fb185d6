"""Planners over plans in [-1, 1]^(horizon x act_dim), ignorant of what the model is (paper 2.3.1).

A planner optimises a batched ``score(plans) -> (n_envs, n_plans)`` callable. It owns its candidate distribution (the
sampler), the shape of its warm start (what ``predict`` passes back as ``state``) and how that warm start is shifted
by one timestep. The random policy of Algorithm 1 draws from the same sampler.
"""

from abc import ABC, abstractmethod
from collections.abc import Callable

import torch as th

from sb3_mbrl.common.checks import check_float, check_int, lookup_class

# score(plans (n_envs, n_plans, horizon, act_dim)) -> (n_envs, n_plans), higher is better
ScoreFn = Callable[[th.Tensor], th.Tensor]


class CorrelatedActionSampler:
    """
    The candidate distribution C of the paper: a_0 ~ U(-1, 1), a_{t+1} = clip(N(a_t, candidate_std), -1, 1).

    :param act_dim: size of an action
    :param candidate_std: std of each step of the clipped random walk (paper 0.2)
    """

    def __init__(self, act_dim: int, candidate_std: float = 0.2):
        self.act_dim = act_dim
        self.candidate_std = candidate_std

    def continue_walk(self, start: th.Tensor, n_steps: int, generator: th.Generator | None) -> th.Tensor:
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

    def sample(
        self,
        n_envs: int,
        n_plans: int,
        horizon: int,
        device: th.device | str = "cpu",
        generator: th.Generator | None = None,
    ) -> th.Tensor:
        """Plans from C, ``(n_envs, n_plans, horizon, act_dim)``."""
        first = th.rand(n_envs, n_plans, self.act_dim, generator=generator, device=device).mul_(2.0).sub_(1.0)
        if horizon == 1:
            return first[:, :, None]
        return th.cat([first[:, :, None], self.continue_walk(first, horizon - 1, generator)], dim=2)

    def next_actions(
        self, previous: th.Tensor, has_previous: th.Tensor, generator: th.Generator | None = None
    ) -> th.Tensor:
        """
        One more step of an open-loop plan from C per env (the random policy of Algorithm 1).

        :param previous: each env's last action, ``(n_envs, act_dim)``
        :param has_previous: False where the episode has just started (then a_0 ~ U(-1, 1)), ``(n_envs,)``
        :return: ``(n_envs, act_dim)`` in [-1, 1]
        """
        fresh = th.rand(previous.shape, generator=generator, device=previous.device).mul_(2.0).sub_(1.0)
        noise = th.randn(previous.shape, generator=generator, device=previous.device)
        walked = (previous + self.candidate_std * noise).clamp_(-1.0, 1.0)
        return th.where(has_previous[:, None], walked, fresh)


class Planner(ABC):
    """
    What every planner provides: ``optimize`` a batched score over plans of ``horizon`` steps, a warm start (its
    ``state``, of ``warm_start_shape``) carried from one timestep to the next and ``shift`` ed in between, and the
    candidate ``sampler``.

    :param horizon: H, plan length
    :param act_dim: size of an action
    :param sampler: the candidate distribution
    """

    def __init__(self, horizon: int, act_dim: int, sampler: CorrelatedActionSampler):
        self.horizon = check_int("horizon", horizon)
        self.act_dim = act_dim
        self.sampler = sampler

    @abstractmethod
    def warm_start_shape(self, n_envs: int) -> tuple[int, ...]:
        """Shape of the warm start of ``n_envs`` envs."""

    @abstractmethod
    def shift(self, warm_start: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """The warm start of the next timestep from this one's (same shape)."""

    @abstractmethod
    def optimize(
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
        :param warm_start: already shifted, ``warm_start_shape(n_envs)``
        :param warm_start_mask: which envs use ``warm_start``, ``(n_envs,)`` bool; default: all
        :return: the action to execute ``(n_envs, act_dim)`` and the new warm start (not yet shifted)
        """


class CEMPlanner(Planner):
    """
    The paper's cross-entropy method (2.3.1), batched over envs and candidates.

    Round 1 scores N candidates: the K shifted elites of the previous timestep (warm start, where available) and
    fresh plans from C. Each further round keeps the K best and resamples N - K from a Gaussian with the elites'
    per-step, per-dimension mean and std. The first action of the best plan of the last round is returned, with the
    K elites as the warm start ``(n_envs, n_elites, horizon, act_dim)``.

    :param horizon: H, plan length
    :param act_dim: size of an action
    :param n_candidates: N, plans scored per round (paper 50)
    :param n_elites: K, plans kept per round (paper 5)
    :param n_iterations: scoring rounds per timestep (paper 3; ``cem_iterations`` of PCPMPC)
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
        check_int("n_candidates", n_candidates)
        check_int("n_elites", n_elites, maximum=n_candidates, maximum_name="n_candidates")
        super().__init__(
            horizon, act_dim, CorrelatedActionSampler(act_dim, check_float("candidate_std", candidate_std))
        )
        self.n_candidates = n_candidates
        self.n_elites = n_elites
        self.n_iterations = check_int("cem_iterations", n_iterations)

    def warm_start_shape(self, n_envs: int) -> tuple[int, ...]:
        return (n_envs, self.n_elites, self.horizon, self.act_dim)

    def shift(self, warm_start: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """Drop each plan's first action and append one more step of C, ``(..., horizon, act_dim)``."""
        last_step = self.sampler.continue_walk(warm_start[..., -1, :], 1, generator)
        return th.cat([warm_start[..., 1:, :], last_step], dim=-2)

    def optimize(
        self,
        score_fn: ScoreFn,
        n_envs: int,
        device: th.device | str = "cpu",
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """:return: first action of the best plan ``(n_envs, act_dim)`` and the elites, best first"""
        plans = self.sampler.sample(n_envs, self.n_candidates, self.horizon, device, generator)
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


# planner="name" -> class, as SB3's policy_aliases
PLANNERS: dict[str, type[Planner]] = {"cem": CEMPlanner}


def resolve_planner(name: str | type[Planner]) -> type[Planner]:
    """The planner class of a ``planner`` setting (a name of ``PLANNERS`` or a ``Planner`` subclass)."""
    return lookup_class("planner", name, PLANNERS, Planner)
