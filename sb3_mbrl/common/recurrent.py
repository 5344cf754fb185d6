"""The paper's RNN (3.3, 3.5): the ACP's one-step network, trained by backpropagation through time (BPTT)."""

import math

import numpy as np
import torch as th
from torch import nn

from sb3_mbrl.common.buffers import TrajectoryBuffer
from sb3_mbrl.common.checks import check_float, check_int
from sb3_mbrl.common.predictors import Batch, PlanConditionalPredictor


class RecurrentPredictor(PlanConditionalPredictor):
    """
    s~_{t+k+1} = f_1(s~_{t+k}, a_{t+k}): the ACP (``plan_range=1``), applied one step at a time to its own
    predictions, "trained via BPTT to minimize prediction error across all timesteps" (paper 3.3). It plans as the
    ACP does (H applications for a horizon H); only its training differs.

    Training: sequences of L steps from D (cut at episode ends), the network rolled out from s_t for L steps on the
    recorded actions, and the loss is the mean over the L steps of the squared error of s~_{t+k} (in units of the
    state's std) and of r~_{t+k} (in units of the one-step reward's std), back-propagated through the whole rollout.
    Curriculum: L grows linearly from 1 at the first gradient step to ``bptt_steps`` after ``curriculum_updates``
    steps (paper: 1 at the beginning of training to 200 at the end), counted over all fits and saved with the model.
    The gradient's norm is clipped to ``max_grad_norm``.

    An epoch (``epoch_size``): ``"starts"``, every training transition of D starts a sequence, as many sequences as
    the ACP has one-step windows (N sequences, N x L predicted steps); ``"transitions"``, N / L sequences, so that an
    epoch predicts as many steps as the ACP's (each transition a target once on average, as truncated BPTT over
    disjoint chunks does) at the ACP's cost per epoch, L times fewer gradient steps than ``"starts"``.

    :param obs_dim: size of a state
    :param act_dim: size of an action
    :param plan_range: must be 1 (the RNN consumes one action per application)
    :param horizon: H, the planning horizon (the validation horizon; the default of ``bptt_steps``)
    :param bptt_steps: the longest training sequence (paper: 200 in Fig. 5; the planning horizon in Fig. 7)
    :param curriculum_updates: gradient steps over which the sequence length grows from 1 to ``bptt_steps``
    :param max_grad_norm: clip the gradient's norm to this (BPTT's gradients can explode)
    :param epoch_size: ``"starts"`` (N sequences per epoch) or ``"transitions"`` (N / L), see above
    :param kwargs: the ACP's network settings (``net_arch``, ``activation_fn``, ``predict_delta``, ``predict_reward``)
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        plan_range: int = 1,
        horizon: int | None = None,
        bptt_steps: int | None = None,
        curriculum_updates: int = 1000,
        max_grad_norm: float = 1.0,
        epoch_size: str = "starts",
        **kwargs,
    ):
        if plan_range != 1:
            raise ValueError(
                f"predictor='rnn' applies the one-step network (the ACP's) step by step: plan_range must be 1, "
                f"got {plan_range}"
            )
        super().__init__(obs_dim, act_dim, plan_range=1, horizon=horizon, **kwargs)
        self.bptt_steps = self.horizon if bptt_steps is None else check_int("bptt_steps", bptt_steps)
        self.curriculum_updates = check_int("curriculum_updates", curriculum_updates, minimum=0)
        self.max_grad_norm = check_float("max_grad_norm", max_grad_norm)
        if epoch_size not in ("starts", "transitions"):
            raise ValueError(f"epoch_size must be 'starts' or 'transitions', got {epoch_size!r}")
        self.epoch_size = epoch_size
        # gradient steps taken over all fits (sets the curriculum), saved as the module's extra state
        self.n_updates = 0

    def get_extra_state(self) -> th.Tensor:
        return th.tensor([int(self.learns_termination), self.n_updates])

    def set_extra_state(self, state: th.Tensor) -> None:
        self.learns_termination, self.n_updates = bool(state[0]), int(state[1])

    @property
    def sequence_length(self) -> int:
        """L of the next training batch: 1 + (bptt_steps - 1) * min(1, n_updates / curriculum_updates)."""
        progress = 1.0 if self.curriculum_updates == 0 else min(1.0, self.n_updates / self.curriculum_updates)
        return 1 + math.floor((self.bptt_steps - 1) * progress)

    def n_training_samples(self, buffer: TrajectoryBuffer) -> int:
        """Sequences per epoch: N, D's training transitions (``epoch_size="starts"``), or ceil(N / L)."""
        n_starts = buffer.n_windows(1)
        return n_starts if self.epoch_size == "starts" else -(-n_starts // self.sequence_length)

    def sample_batch(
        self, buffer: TrajectoryBuffer, batch_size: int, rng: np.random.Generator, validation: bool = False
    ) -> Batch:
        """``(states, actions, rewards, mask, terminations)`` of ``sequence_length`` steps (``SequenceSamples``)."""
        return self._to_tensors(buffer.sample_sequences(batch_size, self.sequence_length, rng, validation))

    def loss(self, batch: Batch) -> th.Tensor:
        """
        # mean_k ||(s~_{t+k} - s_{t+k}) / std_s||^2 (+ reward), s~_{t+k+1} = f_1(s~_{t+k}, a_{t+k}), s~_t = s_t

        (+ the termination head's cross-entropy at every step), over the steps inside their episodes.

        :param batch: ``sample_batch``'s: states ``(batch, L + 1, obs_dim)``, actions ``(batch, L, act_dim)``,
            rewards, mask and terminations ``(batch, L)``
        """
        states, actions, rewards, mask, terminations = batch
        state_scale = self.obs_normalizer.std
        reward_scale = self.target_normalizer.std[self.obs_dim :]
        predicted = states[:, 0]
        squared_errors, termination_logits = [], []
        for step in range(actions.shape[1]):
            output, termination_logit = self.forward_normalized(predicted, actions[:, step : step + 1])
            output = self.target_normalizer.denormalize(output)
            predicted = output[:, : self.obs_dim] + (predicted if self.predict_delta else 0.0)
            error = ((predicted - states[:, step + 1]) / state_scale).pow(2)
            if self.predict_reward:
                reward_error = ((output[:, self.obs_dim :] - rewards[:, step, None]) / reward_scale).pow(2)
                error = th.cat([error, reward_error], dim=-1)
            squared_errors.append(error.mean(dim=-1))
            if termination_logit is not None:
                termination_logits.append(termination_logit)
        weights = mask.to(states.dtype)
        # padding steps (past an episode's end) count for nothing, whatever the model predicts there
        squared = th.where(mask, th.stack(squared_errors, dim=1), 0.0)
        loss = squared.sum() / weights.sum()
        if termination_logits:
            cross_entropy = nn.functional.binary_cross_entropy_with_logits(
                th.stack(termination_logits, dim=1), terminations, reduction="none"
            )
            loss = loss + th.where(mask, cross_entropy, 0.0).sum() / weights.sum()
        return loss

    def gradient_step(self, batch: Batch, optimizer: th.optim.Optimizer) -> th.Tensor:
        loss = super().gradient_step(batch, optimizer)
        self.n_updates += 1
        return loss
