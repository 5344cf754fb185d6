"""What the planner maximises, read in one place: a plan's score from the predictor's rollout of it (paper 2.3.1)."""

from abc import ABC, abstractmethod
from typing import ClassVar

import torch as th

from sb3_mbrl.common.checks import check_float
from sb3_mbrl.common.predictors import Rollout


class Objective(ABC):
    """
    A batched score of rolled-out plans: the mean of its particles' values, or with ``pessimism`` kappa the mean
    minus kappa times their std (a plan whose outcome the model is unsure of scores lower).

    :param pessimism: kappa >= 0; 0: the mean alone
    """

    # whether the predictor must predict rewards for it
    needs_reward: ClassVar[bool] = True
    # whether it reads the x coordinate (then a learned predictor needs the user's x_index)
    needs_x_index: ClassVar[bool] = False

    def __init__(self, pessimism: float = 0.0):
        self.pessimism = check_float("pessimism", pessimism)

    @abstractmethod
    def particle_values(self, states: th.Tensor, rollout: Rollout) -> th.Tensor:
        """The value of each particle of each plan, ``(batch, n_particles)``."""

    def __call__(self, states: th.Tensor, rollout: Rollout, terminal_values: th.Tensor | None = None) -> th.Tensor:
        """
        :param states: the states the plans start from, ``(batch, state_dim)``
        :param rollout: the predictor's rollout of each plan
        :param terminal_values: what each particle's final state is worth beyond the horizon, already discounted,
            added to its value before the particles are aggregated, ``(batch, n_particles)``
        :return: ``(batch,)``, higher is better
        """
        values = self.particle_values(states, rollout)
        if terminal_values is not None:
            values = values + terminal_values
        if not self.pessimism:
            return values.mean(dim=1)
        return values.mean(dim=1) - self.pessimism * values.std(dim=1, correction=0)


class RewardObjective(Objective):
    """The predicted sum of the env's rewards over H, counted until a predicted termination (any env)."""

    def particle_values(self, states: th.Tensor, rollout: Rollout) -> th.Tensor:
        return rollout.returns


class XProgressObjective(Objective):
    """
    The paper's sparse objective r^(s_{t+H}) = s~_{t+H}[x] - s_t[x], the x distance travelled over the plan.

    :param x_index: index of x in the predictor's states
    :param pessimism: kappa, as ``Objective``
    """

    needs_reward = False
    needs_x_index = True

    def __init__(self, x_index: int, pessimism: float = 0.0):
        super().__init__(pessimism)
        self.x_index = x_index

    def particle_values(self, states: th.Tensor, rollout: Rollout) -> th.Tensor:
        return rollout.final_states[..., self.x_index] - states[:, None, self.x_index]


OBJECTIVES: dict[str, type[Objective]] = {"reward": RewardObjective, "x_progress": XProgressObjective}
