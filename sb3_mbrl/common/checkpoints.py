"""
Resumable training: one checkpoint a run continues from after it was stopped (a session's end, a killed job).

``ResumableCheckpointCallback`` keeps, every ``save_freq`` calls, the latest checkpoint of a run in
``<run>/checkpoints/<env steps>/``: the model (``model.zip``), the data it learns from (the MPC algorithms' trajectory
dataset D or an off-policy replay buffer, ``replay_buffer.pkl``), VecNormalize's statistics, and in
``<run>/checkpoints/latest.json`` the env steps, the wall-clock spent so far and the evaluation record up to then.
``SIGUSR1`` to the training process (``kill -USR1 <pid>``) writes one at the next env step, between the periodic
ones, for a job about to be stopped to resume from there. ``sb3_mbrl.train --resume`` continues from it
(``sb3_mbrl.experiment.ResumableExperimentManager``).
"""

import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

from sb3_mbrl.common.files import write_atomic

CHECKPOINTS = "checkpoints"
LATEST = "latest.json"
MODEL = "model.zip"
REPLAY_BUFFER = "replay_buffer.pkl"


def eval_record(evaluation: EvalCallback) -> dict[str, list]:
    """``evaluation``'s record so far (what it writes to ``evaluations.npz``), as JSON-ready lists."""
    return {
        "timesteps": [int(step) for step in evaluation.evaluations_timesteps],
        "results": np.asarray(evaluation.evaluations_results, dtype=np.float64).tolist(),
        "ep_lengths": np.asarray(evaluation.evaluations_length, dtype=np.int64).tolist(),
        "successes": np.asarray(evaluation.evaluations_successes, dtype=bool).tolist(),
    }


def restore_eval_record(evaluation: EvalCallback, record: dict[str, list]) -> None:
    """Give ``evaluation`` the record of a checkpoint, so that it goes on from there (and its best model is the best
    of the whole run)."""
    evaluation.evaluations_timesteps = list(record["timesteps"])
    evaluation.evaluations_results = [list(returns) for returns in record["results"]]
    evaluation.evaluations_length = [list(lengths) for lengths in record["ep_lengths"]]
    evaluation.evaluations_successes = [list(successes) for successes in record["successes"]]
    if record["results"]:
        means = [float(np.mean(returns)) for returns in record["results"]]
        evaluation.best_mean_reward, evaluation.last_mean_reward = max(means), means[-1]


def read_checkpoint(run: Path) -> dict[str, Any] | None:
    """The record of the latest checkpoint of the run in ``run`` (``latest.json``, with ``folder`` made a path),
    or None when it has none."""
    marker = Path(run) / CHECKPOINTS / LATEST
    if not marker.exists():
        return None
    record = json.loads(marker.read_text())
    record["folder"] = marker.parent / record["folder"]
    return record


class ResumableCheckpointCallback(BaseCallback):
    """
    Keep the latest checkpoint of a run, every ``save_freq`` calls (env steps / n_envs, as SB3's
    ``CheckpointCallback``), and at the next call after the process receives ``SIGUSR1`` (training goes on), in
    ``save_path/checkpoints/``. Each is written to a temporary folder renamed into place and ``latest.json`` is
    replaced last, then the older checkpoints are removed: an interrupted save leaves the previous checkpoint whole.

    :param save_freq: calls of the callback between checkpoints
    :param save_path: the run's folder
    :param evaluation: the run's ``EvalCallback``, whose record the checkpoint keeps (place this callback after it,
        so that a checkpoint taken at an evaluation step holds that evaluation)
    :param wall_s_before: seconds this run trained before this process (when it was resumed)
    :param run_settings: recorded with each checkpoint (e.g. the eval frequency and n_envs), for the resumer to check
    :param vec_normalize_path: VecNormalize's statistics go here inside a checkpoint (where the zoo looks for them)
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str | Path,
        evaluation: EvalCallback | None = None,
        wall_s_before: float = 0.0,
        run_settings: dict[str, Any] | None = None,
        vec_normalize_path: str = "vecnormalize.pkl",
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if save_freq < 1:
            raise ValueError(f"save_freq must be >= 1 (calls between checkpoints), got {save_freq}")
        self.save_freq = save_freq
        self.root = Path(save_path) / CHECKPOINTS
        self.evaluation = evaluation
        self.wall_s_before = wall_s_before
        self.run_settings = dict(run_settings or {})
        self.vec_normalize_path = vec_normalize_path
        self._start = time.perf_counter()
        self._requested = False  # a checkpoint asked for by SIGUSR1, written at the next call
        self._previous_handler: Any = None

    def _init_callback(self) -> None:
        self._start = time.perf_counter()
        # signal handlers can only be set from the main thread (not in a Ray worker's thread, for instance)
        if hasattr(signal, "SIGUSR1") and threading.current_thread() is threading.main_thread():
            self._previous_handler = signal.signal(signal.SIGUSR1, self._request_checkpoint)
            if self.verbose > 0:
                every, pid = self.save_freq * self.training_env.num_envs, os.getpid()
                print(f"A checkpoint every {every} env steps, and at the next env step after: kill -USR1 {pid}")

    def _request_checkpoint(self, signum: int, frame: Any) -> None:
        self._requested = True

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0 or self._requested:
            self._requested = False
            self.save()
        return True

    def _on_training_end(self) -> None:
        if self._previous_handler is not None:
            signal.signal(signal.SIGUSR1, self._previous_handler)
            self._previous_handler = None

    def save(self) -> Path:
        """Write a checkpoint at the current env step; returns its folder."""
        steps = self.num_timesteps
        folder, temporary = self.root / str(steps), self.root / f".{steps}.tmp"
        shutil.rmtree(temporary, ignore_errors=True)
        temporary.mkdir(parents=True)
        self.model.save(temporary / MODEL)
        if hasattr(self.model, "save_replay_buffer") and getattr(self.model, "replay_buffer", None) is not None:
            self.model.save_replay_buffer(temporary / REPLAY_BUFFER)
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            (temporary / self.vec_normalize_path).parent.mkdir(parents=True, exist_ok=True)
            vec_normalize.save(str(temporary / self.vec_normalize_path))
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(temporary, folder)
        record = {
            "num_timesteps": steps,
            "folder": folder.name,
            "wall_s": self.wall_s_before + time.perf_counter() - self._start,
            **self.run_settings,
            "evaluations": eval_record(self.evaluation) if self.evaluation is not None else None,
        }
        write_atomic(self.root / LATEST, json.dumps(record))
        for old in self.root.iterdir():
            if old.is_dir() and old != folder:
                shutil.rmtree(old, ignore_errors=True)
        if self.verbose > 0:
            print(f"Checkpoint at {steps} env steps: {folder}")
        return folder


def _read_monitor(path: Path) -> tuple[dict[str, Any], str]:
    """A ``*.monitor.csv`` file's JSON header and the rest of it (column names and episodes)."""
    first, rest = path.read_text().split("\n", 1)
    return json.loads(first[1:]), rest


def _monitor_end(header: dict[str, Any], rest: str) -> float:
    """The wall-clock time (``time.time()``) of a monitor file's last episode end (its start if it has none)."""
    columns, *episodes = [line for line in rest.splitlines() if line]
    if not episodes:
        return header["t_start"]
    return header["t_start"] + float(episodes[-1].split(",")[columns.split(",").index("t")])


def join_monitor_files(run: Path) -> None:
    """
    Before a resumed run's envs write new ``<rank>.monitor.csv`` files, keep the old ones as
    ``<rank>.part<k>.monitor.csv`` and move the start of all of a rank's parts so that its last episode ended now:
    SB3's ``load_results`` then reads the sittings as one run, end to end, without the hours between them on its
    wall-clock.
    """
    now = time.time()
    for monitor in sorted(Path(run).glob("*.monitor.csv")):
        rank = monitor.name[: -len(".monitor.csv")]
        if not rank.isdigit():  # an earlier sitting's part
            continue
        header, rest = _read_monitor(monitor)
        gap = now - _monitor_end(header, rest)
        parts = sorted(Path(run).glob(f"{rank}.part*.monitor.csv"))
        for part in parts:
            part_header, part_rest = _read_monitor(part)
            part_header["t_start"] += gap
            write_atomic(part, "#" + json.dumps(part_header) + "\n" + part_rest)
        header["t_start"] += gap
        write_atomic(
            monitor.with_name(f"{rank}.part{len(parts) + 1}.monitor.csv"), "#" + json.dumps(header) + "\n" + rest
        )
        monitor.unlink()
