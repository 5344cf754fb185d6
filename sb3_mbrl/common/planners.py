"""Planners over plans in [-1, 1]^(horizon x act_dim), ignorant of what the model is (paper 2.3.1).

A planner optimises a batched ``score(plans) -> (n_envs, n_plans)`` callable. It owns its candidate distribution (the
sampler), the shape of its warm start (what ``predict`` passes back as ``state``) and how that warm start is shifted
by one timestep. The random policy of Algorithm 1 draws from the planner's sampler (C, for every planner here).

- ``CEMPlanner``: the paper's cross-entropy method (2.3.1).
- ``ICEMPlanner``: iCEM (Pinneri et al. 2020), colored-noise CEM with a shrinking population, kept elites and momentum.
- ``RandomShootingPlanner``: the best of N independent plans (Nagabandi et al. 2017).
"""

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import NamedTuple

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


def top_plans(score_fn: ScoreFn, plans: th.Tensor, n_best: int) -> tuple[th.Tensor, th.Tensor]:
    """
    Score ``plans`` ``(n_envs, n_plans, horizon, act_dim)`` and keep each env's ``n_best``, best first (NaN scores
    lose).

    :return: the plans ``(n_envs, n_best, horizon, act_dim)`` and their scores ``(n_envs, n_best)``
    """
    scores = th.nan_to_num(score_fn(plans), nan=-th.inf)
    best = th.topk(scores, n_best, dim=1)
    return th.take_along_dim(plans, best.indices[:, :, None, None], dim=1), best.values


def colored_noise(
    exponent: float, shape: tuple[int, ...], generator: th.Generator | None = None, device: th.device | str = "cpu"
) -> th.Tensor:
    """
    Gaussian noise with power spectral density ~ 1 / f^exponent along the last axis (0 white, 1 pink, 2 red / a
    random walk), unit variance, drawn in torch with ``generator``: the spectral method of the ``colorednoise``
    package (Timmer and Koenig 1995), as iCEM draws its candidates.

    :param shape: ``(..., n_samples)``, time last
    """
    n_samples = shape[-1]
    if exponent == 0.0 or n_samples < 2:
        return th.randn(shape, generator=generator, device=device)
    frequencies = th.fft.rfftfreq(n_samples, device=device)
    frequencies[0] = 1.0 / n_samples  # the lowest frequency the window resolves stands in for f = 0
    amplitude = frequencies.pow(-exponent / 2.0)
    real = th.randn(*shape[:-1], len(frequencies), generator=generator, device=device).mul_(amplitude)
    imaginary = th.randn(*shape[:-1], len(frequencies), generator=generator, device=device).mul_(amplitude)
    # f = 0 (and the Nyquist frequency of an even window) are real: their power goes into the real part
    imaginary[..., 0] = 0.0
    real[..., 0] *= math.sqrt(2.0)
    if n_samples % 2 == 0:
        imaginary[..., -1] = 0.0
        real[..., -1] *= math.sqrt(2.0)
    weights = amplitude[1:].clone()
    weights[-1] *= (1 + n_samples % 2) / 2.0
    expected_std = 2.0 * weights.square().sum().sqrt() / n_samples
    return th.fft.irfft(th.complex(real, imaginary), n=n_samples).div_(expected_std)


class PlanChoice(NamedTuple):
    """The plan a planner's last ``optimize`` executes the first action of, and the score it was chosen by."""

    plans: th.Tensor  # (n_envs, horizon, act_dim)
    scores: th.Tensor  # (n_envs,)


class Planner(ABC):
    """
    What every planner provides: ``optimize`` a batched score over plans of ``horizon`` steps, a warm start (its
    ``state``, of ``warm_start_shape``) carried from one timestep to the next and ``shift`` ed in between, and the
    candidate ``sampler``. After ``optimize``, ``last_choice`` holds the chosen plans and their scores (what the
    exploitation gap compares with the realised return).

    :param horizon: H, plan length
    :param act_dim: size of an action
    :param sampler: the candidate distribution
    """

    def __init__(self, horizon: int, act_dim: int, sampler: CorrelatedActionSampler):
        self.horizon = check_int("horizon", horizon)
        self.act_dim = act_dim
        self.sampler = sampler
        self.last_choice: PlanChoice | None = None

    @property
    @abstractmethod
    def evaluations_per_step(self) -> int:
        """Plans scored per ``optimize`` call and env (model evaluations per timestep: the planning budget)."""

    @abstractmethod
    def warm_start_shape(self, n_envs: int) -> tuple[int, ...]:
        """Shape of the warm start of ``n_envs`` envs."""

    def shift(self, warm_start: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """
        The warm start of the next timestep from this one's (same shape): by default each plan loses its first action
        and gains one more step of C, ``(..., horizon, act_dim)``.
        """
        last_step = self.sampler.continue_walk(warm_start[..., -1, :], 1, generator)
        return th.cat([warm_start[..., 1:, :], last_step], dim=-2)

    @abstractmethod
    def optimize(
        self,
        score_fn: ScoreFn,
        n_envs: int,
        device: th.device | str = "cpu",
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
        extra_plans: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        :param score_fn: batched objective of plans ``(n_envs, n, horizon, act_dim)`` -> ``(n_envs, n)``
        :param n_envs: number of independent problems
        :param warm_start: already shifted, ``warm_start_shape(n_envs)``
        :param warm_start_mask: which envs use ``warm_start``, ``(n_envs,)`` bool; default: all
        :param extra_plans: plans proposed from outside (a learned actor's), scored with the first round's
            candidates (on top of the budget), ``(n_envs, n_extra, horizon, act_dim)``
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

    @property
    def evaluations_per_step(self) -> int:
        return self.n_candidates * self.n_iterations

    def warm_start_shape(self, n_envs: int) -> tuple[int, ...]:
        return (n_envs, self.n_elites, self.horizon, self.act_dim)

    def optimize(
        self,
        score_fn: ScoreFn,
        n_envs: int,
        device: th.device | str = "cpu",
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
        extra_plans: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """:return: first action of the best plan ``(n_envs, act_dim)`` and the elites, best first"""
        plans = self.sampler.sample(n_envs, self.n_candidates, self.horizon, device, generator)
        if warm_start is not None:
            seeded = plans[:, : self.n_elites]
            if warm_start_mask is not None:
                warm_start = th.where(warm_start_mask[:, None, None, None], warm_start, seeded)
            plans = th.cat([warm_start, plans[:, self.n_elites :]], dim=1)
        if extra_plans is not None:
            plans = th.cat([plans, extra_plans], dim=1)
        elites, scores = top_plans(score_fn, plans, self.n_elites)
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
            plans = th.cat([elites, (mean + std * noise).clamp_(-1.0, 1.0)], dim=1)
            elites, scores = top_plans(score_fn, plans, self.n_elites)
        self.last_choice = PlanChoice(elites[:, 0], scores[:, 0])
        return elites[:, 0, 0], elites


class ICEMPlanner(CEMPlanner):
    """
    iCEM (Pinneri et al. 2020, "Sample-efficient cross-entropy method for real-time planning", Algorithm 1), batched
    over envs and candidates.

    At each timestep the mean plan is the previous timestep's, shifted (zeros at first), and the std restarts at
    ``init_std``. Iteration i draws ``max(N / population_decay^i, 2K)`` plans mean + std * colored noise (exponent
    ``noise_beta`` over time), clipped to [-1, 1], and adds ``keep_elites_fraction`` of the elites: the previous
    iteration's, or at i = 0 the previous timestep's shifted elites; the last iteration adds the mean plan too. Mean
    and std follow the K elites with ``momentum`` (new = momentum * old + (1 - momentum) * elites'). The first action
    of the best plan scored this timestep is executed. The warm start ``(n_envs, 1 + K, horizon, act_dim)`` is the
    mean plan followed by the K elites.

    :param horizon: H, plan length
    :param act_dim: size of an action
    :param n_candidates: N, the first iteration's population (iCEM's N)
    :param n_elites: K (iCEM's K)
    :param n_iterations: CEM iterations per timestep (iCEM's CEM-iterations)
    :param candidate_std: step std of C, the random policy of Algorithm 1 (iCEM does not sample from C)
    :param noise_beta: exponent beta of the colored noise over time (iCEM: 0.25 HalfCheetah, 2-3 elsewhere)
    :param population_decay: gamma, the population shrinks by this factor per iteration (iCEM 1.25)
    :param keep_elites_fraction: xi, share of the elites carried into the next iteration and timestep (iCEM 0.3)
    :param momentum: alpha, weight of the old mean and std in each update (iCEM 0.1)
    :param init_std: std of the first iteration, in [-1, 1] units (iCEM 0.5: a quarter of the action range)
    """

    def __init__(
        self,
        horizon: int,
        act_dim: int,
        n_candidates: int = 50,
        n_elites: int = 5,
        n_iterations: int = 3,
        candidate_std: float = 0.2,
        noise_beta: float = 2.0,
        population_decay: float = 1.25,
        keep_elites_fraction: float = 0.3,
        momentum: float = 0.1,
        init_std: float = 0.5,
    ):
        super().__init__(horizon, act_dim, n_candidates, n_elites, n_iterations, candidate_std)
        self.noise_beta = check_float("noise_beta", noise_beta)
        self.population_decay = check_float("population_decay", population_decay, minimum=1.0)
        self.keep_elites_fraction = check_float("keep_elites_fraction", keep_elites_fraction, below=1.0 + 1e-12)
        self.momentum = check_float("momentum", momentum, below=1.0)
        self.init_std = check_float("init_std", init_std)
        self.n_kept = math.ceil(self.keep_elites_fraction * n_elites)

    def population(self, iteration: int) -> int:
        """Fresh plans drawn in ``iteration`` (0-based): max(N / gamma^i, 2K), at most N."""
        return min(max(int(self.n_candidates / self.population_decay**iteration), 2 * self.n_elites), self.n_candidates)

    @property
    def evaluations_per_step(self) -> int:
        # every iteration adds the kept elites (at i = 0 the previous timestep's), the last one the mean plan
        fresh = sum(self.population(i) for i in range(self.n_iterations))
        return fresh + self.n_kept * self.n_iterations + 1

    def warm_start_shape(self, n_envs: int) -> tuple[int, ...]:
        return (n_envs, 1 + self.n_elites, self.horizon, self.act_dim)

    def shift(self, warm_start: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
        """Drop each plan's first action; append 0 to the mean plan and a draw N(0, init_std) to the elites."""
        last_step = th.randn(warm_start[..., -1:, :].shape, generator=generator, device=warm_start.device)
        last_step = last_step.mul_(self.init_std).clamp_(-1.0, 1.0)
        last_step[..., 0, :, :] = 0.0
        return th.cat([warm_start[..., 1:, :], last_step], dim=-2)

    def optimize(
        self,
        score_fn: ScoreFn,
        n_envs: int,
        device: th.device | str = "cpu",
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
        extra_plans: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """:return: first action of the best plan scored ``(n_envs, act_dim)`` and [mean plan, elites best first]"""
        shape = (n_envs, 1, self.horizon, self.act_dim)
        mean = th.zeros(shape, device=device)
        std = th.full(shape, self.init_std, device=device)
        kept = None  # plans carried into the next iteration, (n_envs, n_kept, horizon, act_dim)
        if warm_start is not None:
            warm_mean, warm_elites = warm_start[:, :1], warm_start[:, 1 : 1 + self.n_kept]
            if warm_start_mask is not None:  # envs without a warm start: the zero mean and fresh would-be kept plans
                keep = warm_start_mask[:, None, None, None]
                warm_mean = th.where(keep, warm_mean, mean)
                warm_elites = th.where(keep, warm_elites, self._sample(mean, std, self.n_kept, generator))
            mean, kept = warm_mean, warm_elites
        best_plan = best_score = None
        for iteration in range(self.n_iterations):
            plans = self._sample(mean, std, self.population(iteration), generator)
            if kept is None:  # a cold start draws the would-be kept plans fresh, so every step scores as many
                kept = self._sample(mean, std, self.n_kept, generator)
            extra = [kept, mean] if iteration == self.n_iterations - 1 else [kept]
            if iteration == 0 and extra_plans is not None:
                extra.append(extra_plans)
            plans = th.cat([plans, *extra], dim=1)
            elites, scores = top_plans(score_fn, plans, self.n_elites)
            if best_score is None:
                best_plan, best_score = elites[:, :1], scores[:, :1]
            else:
                better = scores[:, :1] > best_score
                best_plan = th.where(better[:, :, None, None], elites[:, :1], best_plan)
                best_score = th.where(better, scores[:, :1], best_score)
            # momentum on the elites' per-step, per-dimension mean and std
            mean = self.momentum * mean + (1.0 - self.momentum) * elites.mean(dim=1, keepdim=True)
            std = self.momentum * std + (1.0 - self.momentum) * elites.std(dim=1, keepdim=True, correction=0)
            kept = elites[:, : self.n_kept]
        self.last_choice = PlanChoice(best_plan[:, 0], best_score[:, 0])
        return best_plan[:, 0, 0], th.cat([mean, elites], dim=1)

    def _sample(self, mean: th.Tensor, std: th.Tensor, n_plans: int, generator: th.Generator | None) -> th.Tensor:
        """``n_plans`` of mean + std * colored noise, clipped, ``(n_envs, n_plans, horizon, act_dim)``."""
        n_envs = mean.shape[0]
        noise = colored_noise(
            self.noise_beta, (n_envs, n_plans, self.act_dim, self.horizon), generator, mean.device
        ).transpose(-1, -2)
        return (mean + std * noise).clamp_(-1.0, 1.0)


class RandomShootingPlanner(Planner):
    """
    Random shooting (Nagabandi et al. 2017): score N independent plans, execute the best one's first action.

    :param horizon: H, plan length
    :param act_dim: size of an action
    :param n_candidates: N, plans scored per timestep
    :param candidate_std: step std of C, the random policy of Algorithm 1 (and of the plans with ``"correlated"``)
    :param candidate_distribution: ``"uniform"`` (every action i.i.d. U(-1, 1), Nagabandi et al.) or
        ``"correlated"`` (the paper's C)
    :param keep_best: also score the previous timestep's best plan, shifted (not in Nagabandi et al.)
    """

    def __init__(
        self,
        horizon: int,
        act_dim: int,
        n_candidates: int = 150,
        candidate_std: float = 0.2,
        candidate_distribution: str = "uniform",
        keep_best: bool = False,
    ):
        super().__init__(
            horizon, act_dim, CorrelatedActionSampler(act_dim, check_float("candidate_std", candidate_std))
        )
        if candidate_distribution not in ("uniform", "correlated"):
            raise ValueError(
                f"candidate_distribution must be 'uniform' or 'correlated', got {candidate_distribution!r}"
            )
        self.n_candidates = check_int("n_candidates", n_candidates)
        self.candidate_distribution = candidate_distribution
        self.keep_best = bool(keep_best)

    @property
    def evaluations_per_step(self) -> int:
        return self.n_candidates

    def warm_start_shape(self, n_envs: int) -> tuple[int, ...]:
        return (n_envs, 1, self.horizon, self.act_dim)

    def optimize(
        self,
        score_fn: ScoreFn,
        n_envs: int,
        device: th.device | str = "cpu",
        warm_start: th.Tensor | None = None,
        warm_start_mask: th.Tensor | None = None,
        generator: th.Generator | None = None,
        extra_plans: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor]:
        """:return: first action of the best plan ``(n_envs, act_dim)`` and that plan ``(n_envs, 1, horizon, act_dim)``"""
        if self.candidate_distribution == "uniform":
            shape = (n_envs, self.n_candidates, self.horizon, self.act_dim)
            plans = th.rand(shape, generator=generator, device=device).mul_(2.0).sub_(1.0)
        else:
            plans = self.sampler.sample(n_envs, self.n_candidates, self.horizon, device, generator)
        if self.keep_best and warm_start is not None:
            if warm_start_mask is not None:
                warm_start = th.where(warm_start_mask[:, None, None, None], warm_start, plans[:, :1])
            plans = th.cat([warm_start, plans[:, 1:]], dim=1)
        if extra_plans is not None:
            plans = th.cat([plans, extra_plans], dim=1)
        best, scores = top_plans(score_fn, plans, 1)
        self.last_choice = PlanChoice(best[:, 0], scores[:, 0])
        return best[:, 0, 0], best


# planner="name" -> class, as SB3's policy_aliases
PLANNERS: dict[str, type[Planner]] = {
    "cem": CEMPlanner,
    "icem": ICEMPlanner,
    "random_shooting": RandomShootingPlanner,
}


def resolve_planner(name: str | type[Planner]) -> type[Planner]:
    """The planner class of a ``planner`` setting (a name of ``PLANNERS`` or a ``Planner`` subclass)."""
    return lookup_class("planner", name, PLANNERS, Planner)
