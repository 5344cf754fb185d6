"""Trajectory dataset D of Algorithm 1: whole episodes, sampled as training windows."""

import copy
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np


class WindowSamples(NamedTuple):
    """A batch of training windows (s_t, a_t..a_{t+R'-1}, s_{t+R'}), numpy arrays.

    :param states: s_t, ``(batch, obs_dim)``
    :param actions: a_t..a_{t+R'-1} padded with zeros to ``plan_range``, ``(batch, plan_range, act_dim)``
    :param n_steps: R' of each window, ``(batch,)``
    :param next_states: s_{t+R'}, ``(batch, obs_dim)``
    :param reward_sums: r_t + ... + r_{t+R'-1}, ``(batch,)``
    :param terminations: 1.0 where the episode terminated at s_{t+R'}, else 0.0, ``(batch,)``
    """

    states: np.ndarray
    actions: np.ndarray
    n_steps: np.ndarray
    next_states: np.ndarray
    reward_sums: np.ndarray
    terminations: np.ndarray


class SequenceSamples(NamedTuple):
    """A batch of state sequences s_t..s_{t+L} under the actions taken (BPTT's training data), numpy arrays.

    A sequence that would run past its episode's end is cut there: the steps after it are padding, ``mask`` False.

    :param states: s_t..s_{t+L}, ``(batch, L + 1, obs_dim)``
    :param actions: a_t..a_{t+L-1}, ``(batch, L, act_dim)``
    :param rewards: r_t..r_{t+L-1}, ``(batch, L)``
    :param mask: True where step k of the sequence lies inside its episode, ``(batch, L)``
    :param terminations: 1.0 at the step whose next state is the episode's terminal state, else 0.0, ``(batch, L)``
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    mask: np.ndarray
    terminations: np.ndarray


class _FlatSplit(NamedTuple):
    # Episode e occupies slots [starts[e], starts[e] + lengths[e]] of ``states`` (lengths[e] + 1 states, the last one
    # is the terminal or truncation observation); actions[i] / rewards[i] belong to the transition leaving states[i],
    # and are zero on an episode's last slot. reward_cumsum[j] = sum of rewards[:j]. terminated[e]: whether episode e
    # ended by termination (not by truncation), so that its last state is terminal.
    states: np.ndarray
    actions: np.ndarray
    reward_cumsum: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    terminated: np.ndarray


class TrajectoryBuffer:
    """
    Episodes of the on-policy data aggregation loop, stored once and sampled as windows that never cross an
    episode end. Memory grows with the number of transitions, not with the window length R.

    An episode that ended by termination (a Hopper that fell) gives windows that end at its terminal state too:
    a window of length R' starting fewer than R' steps before the end is cut there (shorter, marked terminated), so
    that episodes shorter than R are training data and the model can learn where plans terminate. A truncated
    episode (time limit, end of ``learn``) says nothing about what follows, and gives only whole windows.

    Whole episodes are assigned to the training or the held-out validation split as they arrive (one in every
    ``1 / validation_fraction`` episodes, the first after about half that many: the 5th with 0.1), so that the
    validation loss is measured on trajectories the predictor never saw.

    :param obs_dim: size of a state
    :param act_dim: size of an action
    :param buffer_size: transitions kept; the oldest whole episodes are dropped beyond it
    :param validation_fraction: fraction of episodes held out for the validation loss, in [0, 1)
    """

    def __init__(self, obs_dim: int, act_dim: int, buffer_size: int = 1_000_000, validation_fraction: float = 0.1):
        if buffer_size < 1:
            raise ValueError(f"buffer_size must be >= 1 transition, got {buffer_size}")
        if not 0.0 <= validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must be in [0, 1), got {validation_fraction}")
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.buffer_size = buffer_size
        self.validation_fraction = validation_fraction
        # each episode: (states (T + 1, obs_dim), actions (T, act_dim), rewards (T,)), float32
        self.episodes: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.is_validation: list[bool] = []
        self.terminated: list[bool] = []
        self.n_episodes_added = 0
        # transitions ever added, those dropped beyond buffer_size included
        self.n_transitions_added = 0
        self._flat_cache: dict[bool, _FlatSplit] = {}

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def n_transitions(self) -> int:
        return sum(len(actions) for _, actions, _ in self.episodes)

    @property
    def nbytes(self) -> int:
        """Memory held by D: its episodes' arrays and the flat copies of its splits that sampling uses."""
        episodes = sum(array.nbytes for episode in self.episodes for array in episode)
        return episodes + sum(array.nbytes for split in self._flat_cache.values() for array in split)

    @property
    def has_terminations(self) -> bool:
        """Whether D holds an episode that ended by termination."""
        return any(self.terminated)

    def add_episode(
        self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, terminated: bool = False
    ) -> None:
        """
        Add one episode.

        :param states: s_0..s_T, ``(T + 1, obs_dim)``
        :param actions: a_0..a_{T-1} in the planner's [-1, 1] space, ``(T, act_dim)``
        :param rewards: r_0..r_{T-1}, ``(T,)``
        :param terminated: the episode ended by termination at s_T (False: truncated, or still running)
        """
        states = np.asarray(states, dtype=np.float32).reshape(-1, self.obs_dim)
        actions = np.asarray(actions, dtype=np.float32).reshape(-1, self.act_dim)
        rewards = np.asarray(rewards, dtype=np.float32).reshape(-1)
        if len(actions) == 0:
            return
        if len(states) != len(actions) + 1 or len(rewards) != len(actions):
            raise ValueError(
                f"an episode needs T + 1 states, T actions and T rewards, got {len(states)}, {len(actions)}, {len(rewards)}"
            )
        if not (np.isfinite(states).all() and np.isfinite(actions).all() and np.isfinite(rewards).all()):
            raise ValueError("episode contains non-finite states, actions or rewards; it was not added")
        fraction = self.validation_fraction
        k = self.n_episodes_added
        self.is_validation.append(bool(np.floor((k + 1) * fraction + 0.5) > np.floor(k * fraction + 0.5)))
        self.episodes.append((states, actions, rewards))
        self.terminated.append(bool(terminated))
        self.n_episodes_added += 1
        self.n_transitions_added += len(actions)
        while self.n_transitions > self.buffer_size and len(self.episodes) > 1:
            self.episodes.pop(0)
            self.is_validation.pop(0)
            self.terminated.pop(0)
        self._flat_cache.clear()

    def with_episodes(self, episodes: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> "TrajectoryBuffer":
        """
        A copy of D with ``episodes`` (states, actions, rewards each, as ``add_episode``'s) added as truncated
        episodes; D itself is unchanged. The copy shares D's episode arrays, which are never written in place.
        """
        dataset = copy.copy(self)
        dataset.episodes, dataset.is_validation = list(self.episodes), list(self.is_validation)
        dataset.terminated, dataset._flat_cache = list(self.terminated), {}
        for states, actions, rewards in episodes:
            dataset.add_episode(states, actions, rewards)
        return dataset

    def _flat(self, validation: bool) -> _FlatSplit:
        if validation not in self._flat_cache:
            chosen_index = [i for i, held_out in enumerate(self.is_validation) if held_out == validation]
            chosen = [self.episodes[i] for i in chosen_index]
            terminated = np.array([self.terminated[i] for i in chosen_index], dtype=bool)
            lengths = np.array([len(actions) for _, actions, _ in chosen], dtype=np.int64)
            starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64)
            states = np.concatenate([s for s, _, _ in chosen]) if chosen else np.zeros((0, self.obs_dim), np.float32)
            pad_action = np.zeros((1, self.act_dim), np.float32)
            actions = (
                np.concatenate([np.concatenate([a, pad_action]) for _, a, _ in chosen]) if chosen else states[:, :0]
            )
            rewards = np.concatenate([np.append(r, 0.0) for _, _, r in chosen]) if chosen else np.zeros(0)
            reward_cumsum = np.concatenate([[0.0], np.cumsum(rewards, dtype=np.float64)])
            self._flat_cache[validation] = _FlatSplit(states, actions, reward_cumsum, starts, lengths, terminated)
        return self._flat_cache[validation]

    def _window_counts(self, flat: _FlatSplit, n_steps: int, include_terminal: bool) -> np.ndarray:
        """Windows of ``n_steps`` per episode: every start of a terminated episode, whole windows elsewhere."""
        whole = np.maximum(flat.lengths - n_steps + 1, 0)
        return np.where(flat.terminated, flat.lengths, whole) if include_terminal else whole

    def n_windows(self, n_steps: int, validation: bool = False, include_terminal: bool = True) -> int:
        """Number of distinct windows of ``n_steps`` actions in a split (terminal windows cut short included)."""
        return int(self._window_counts(self._flat(validation), n_steps, include_terminal).sum())

    def episode_ids(self, validation: bool = False) -> np.ndarray:
        """
        Stable ids of a split's episodes, in storage order: the order in which they were added (0 for the first
        ever), which dropping the oldest episodes does not change. ``(n_episodes_in_split,)``
        """
        first_id = self.n_episodes_added - len(self.episodes)
        return np.array(
            [first_id + i for i, held_out in enumerate(self.is_validation) if held_out == validation], dtype=np.int64
        )

    def states(self, validation: bool = False) -> np.ndarray:
        """All stored states of a split, ``(n_states, obs_dim)``."""
        return self._flat(validation).states

    def sample_windows(
        self,
        batch_size: int,
        plan_range: int,
        window_lengths: Sequence[int],
        rng: np.random.Generator,
        validation: bool = False,
        include_terminal: bool = True,
        episode_weights: np.ndarray | None = None,
    ) -> WindowSamples:
        """
        Sample windows uniformly among all windows of the split, each with a length R' drawn uniformly from
        ``window_lengths`` (every R' <= ``plan_range``); with ``include_terminal``, windows of terminated episodes
        that would run past the terminal state end there (their R' is shorter).

        :param episode_weights: each window of the split's i-th episode (``episode_ids`` order) is drawn with
            probability proportional to ``episode_weights[i]`` (a bootstrap resample of D counts each episode 0, 1, 2...
            times), ``(n_episodes_in_split,)``; None: all windows alike

        :return: the batch, actions zero-padded to ``(batch_size, plan_range, act_dim)``
        """
        flat = self._flat(validation)
        window_lengths = np.asarray(window_lengths, dtype=np.int64)
        if window_lengths.min() < 1 or window_lengths.max() > plan_range:
            raise ValueError(f"window_lengths must lie in [1, plan_range={plan_range}], got {window_lengths}")
        n_steps = rng.choice(window_lengths, size=batch_size)
        starts = np.empty(batch_size, dtype=np.int64)
        episodes = np.empty(batch_size, dtype=np.int64)
        for length in np.unique(n_steps):
            chosen = n_steps == length
            counts = self._window_counts(flat, length, include_terminal)
            total = int(counts.sum())
            if total == 0:
                split = "validation" if validation else "training"
                raise ValueError(f"no {split} episode has {length} steps or more; collect more data first")
            if episode_weights is None:
                cumulative = np.cumsum(counts)
                draw = rng.integers(total, size=int(chosen.sum()))
                episode = np.searchsorted(cumulative, draw, side="right")
                offset = draw - (cumulative[episode] - counts[episode])
            else:
                weighted = counts * np.asarray(episode_weights, dtype=np.float64)
                if weighted.sum() <= 0:
                    raise ValueError(f"episode_weights give no weight to any episode with {length} steps or more")
                episode = rng.choice(len(counts), size=int(chosen.sum()), p=weighted / weighted.sum())
                offset = rng.integers(counts[episode])
            starts[chosen] = flat.starts[episode] + offset
            episodes[chosen] = episode
        # a terminal window stops at its episode's last state
        episode_ends = flat.starts[episodes] + flat.lengths[episodes]
        n_steps = np.minimum(n_steps, episode_ends - starts)
        steps = np.arange(plan_range)
        action_index = np.minimum(starts[:, None] + steps[None, :], len(flat.actions) - 1)
        actions = flat.actions[action_index] * (steps[None, :] < n_steps[:, None])[..., None]
        ends = starts + n_steps
        return WindowSamples(
            states=flat.states[starts],
            actions=actions.astype(np.float32),
            n_steps=n_steps,
            next_states=flat.states[ends],
            reward_sums=(flat.reward_cumsum[ends] - flat.reward_cumsum[starts]).astype(np.float32),
            terminations=(flat.terminated[episodes] & (ends == episode_ends)).astype(np.float32),
        )

    def sample_sequences(
        self, batch_size: int, length: int, rng: np.random.Generator, validation: bool = False
    ) -> SequenceSamples:
        """
        Sequences of ``length`` steps starting at transitions drawn uniformly among the split's transitions; one that
        starts fewer than ``length`` steps before its episode's end is cut there (``mask``).

        :return: the batch, ``states`` ``(batch_size, length + 1, obs_dim)``
        """
        if length < 1:
            raise ValueError(f"length must be >= 1 step, got {length}")
        flat = self._flat(validation)
        total = int(flat.lengths.sum())
        if total == 0:
            split = "validation" if validation else "training"
            raise ValueError(f"no {split} transition in D; collect more data first")
        cumulative = np.cumsum(flat.lengths)
        draw = rng.integers(total, size=batch_size)
        episodes = np.searchsorted(cumulative, draw, side="right")
        starts = flat.starts[episodes] + draw - (cumulative[episodes] - flat.lengths[episodes])
        episode_ends = flat.starts[episodes] + flat.lengths[episodes]
        steps = np.arange(length)
        mask = starts[:, None] + steps[None, :] < episode_ends[:, None]
        # padding steps repeat the episode's last state (and its zero action)
        state_index = np.minimum(starts[:, None] + np.arange(length + 1)[None, :], episode_ends[:, None])
        action_index = state_index[:, :-1]
        rewards = (flat.reward_cumsum[action_index + 1] - flat.reward_cumsum[action_index]) * mask
        terminations = flat.terminated[episodes][:, None] & (action_index + 1 == episode_ends[:, None]) & mask
        return SequenceSamples(
            states=flat.states[state_index],
            actions=flat.actions[action_index] * mask[..., None],
            rewards=rewards.astype(np.float32),
            mask=mask,
            terminations=terminations.astype(np.float32),
        )

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_flat_cache"] = {}
        return state

    def __setstate__(self, state: dict) -> None:
        # datasets saved before episodes were marked terminated: none was
        state.setdefault("terminated", [False] * len(state["episodes"]))
        state.setdefault("n_transitions_added", sum(len(actions) for _, actions, _ in state["episodes"]))
        self.__dict__.update(state)
