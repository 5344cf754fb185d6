"""
The zoo's ``ExperimentManager`` with resumable runs, for ``python -m sb3_mbrl.train``:

- ``--checkpoint-freq N`` keeps one checkpoint every N env steps (a multiple of ``--eval-freq``): the model, its
  dataset D or replay buffer, VecNormalize's statistics and the evaluation record (``sb3_mbrl.common.checkpoints``);
- ``--resume`` continues the latest run of ``--algo`` on ``--env`` under ``-f`` from its checkpoint, in the same
  folder, up to ``-n`` env steps in all: its ``evaluations.npz``, monitor files and TensorBoard curves go on where the
  checkpoint left them.

``SIGUSR1`` to the training process (``kill -USR1 <pid>``, printed at the start) writes a checkpoint at the next env
step, so that a job about to be stopped resumes from there; training goes on until the job is stopped.

A resumed run is the same experiment but not bit for bit the run it would have been: the episodes that were under
way at the checkpoint start again (the checkpoint's D keeps their steps so far, as truncated episodes), and the
random streams start again from the seed.
"""

import argparse
from pathlib import Path
from typing import Any

from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.utils import get_latest_run_id
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import EvalCallback

from sb3_mbrl.common.checkpoints import (
    MODEL,
    ResumableCheckpointCallback,
    join_monitor_files,
    read_checkpoint,
    restore_eval_record,
)


def resume_options(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """This project's resumption options in a ``sb3_mbrl.train`` command line, and the rest for the zoo."""
    parser = argparse.ArgumentParser(prog="python -m sb3_mbrl.train", add_help=False)
    parser.add_argument(
        "--checkpoint-freq",
        type=int,
        default=0,
        help="keep one checkpoint to resume from every N env steps (a multiple of --eval-freq); 0: none",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the latest run of --algo on --env under -f from its checkpoint, to -n env steps in all",
    )
    options, rest = parser.parse_known_args(argv)
    if options.checkpoint_freq < 0:
        parser.error(f"--checkpoint-freq must be >= 0 env steps, got {options.checkpoint_freq}")
    if any(arg in ("-h", "--help") for arg in rest):
        print(parser.format_help().replace("usage:", "sb3_mbrl's options, beside the zoo's below:\nusage:", 1))
    return options, rest


class ResumableExperimentManager(ExperimentManager):
    """``ExperimentManager`` that writes a resumable checkpoint every ``checkpoint_freq`` env steps and, with
    ``resume``, continues the latest run from its checkpoint (see the module's docstring)."""

    def __init__(self, *args, checkpoint_freq: int = 0, resume: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self.checkpoint_freq = checkpoint_freq
        self.checkpoint: dict[str, Any] | None = None
        self._eval_freq_steps = self.eval_freq  # before create_callbacks divides it by n_envs
        if resume:
            self._resume_latest_run()

    def _resume_latest_run(self) -> None:
        run_id = get_latest_run_id(self.log_path, self.env_name)
        run = Path(self.log_path) / f"{self.env_name}_{run_id}"
        if run_id == 0 or not run.is_dir():
            raise FileNotFoundError(f"--resume: no run of {self.algo} on {self.env_name} in {self.log_path}")
        checkpoint = read_checkpoint(run)
        if checkpoint is None:
            raise FileNotFoundError(f"--resume: {run} has no checkpoint (train it with --checkpoint-freq)")
        if checkpoint.get("eval_freq") != self._eval_freq_steps:
            raise ValueError(
                f"--resume: {run} was trained with --eval-freq {checkpoint.get('eval_freq')}, this command gives "
                f"{self._eval_freq_steps}: resume with the same --eval-freq"
            )
        print(f"Resuming {run} from its checkpoint at {checkpoint['num_timesteps']} env steps")
        self.checkpoint = checkpoint
        self.save_path = str(run)
        self.params_path = f"{self.save_path}/{self.env_name}"
        self.trained_agent = str(checkpoint["folder"] / MODEL)
        self.continue_training = True
        join_monitor_files(run)

    def create_callbacks(self) -> None:
        super().create_callbacks()
        evaluation = next((callback for callback in self.callbacks if isinstance(callback, EvalCallback)), None)
        if self.checkpoint is not None:
            if self.checkpoint.get("n_envs") != self.n_envs:
                raise ValueError(
                    f"--resume: the run was trained with n_envs={self.checkpoint.get('n_envs')}, its hyperparameters "
                    f"now give {self.n_envs}"
                )
            if evaluation is not None and self.checkpoint.get("evaluations") is not None:
                restore_eval_record(evaluation, self.checkpoint["evaluations"])
        if self.checkpoint_freq > 0:
            # both count calls (vec env steps), as the zoo's callbacks do: create_callbacks divided eval_freq
            checkpoint_calls = max(self.checkpoint_freq // self.n_envs, 1)
            if evaluation is not None and checkpoint_calls % self.eval_freq != 0:
                raise ValueError(
                    f"--checkpoint-freq {self.checkpoint_freq} must be a multiple of --eval-freq "
                    f"{self._eval_freq_steps}, so that a resumed run evaluates at the same env steps"
                )
            self.callbacks.append(  # after the EvalCallback: a checkpoint at an evaluation step holds that evaluation
                ResumableCheckpointCallback(
                    checkpoint_calls,
                    self.save_path,
                    evaluation,
                    wall_s_before=self.checkpoint["wall_s"] if self.checkpoint is not None else 0.0,
                    run_settings={"eval_freq": self._eval_freq_steps, "n_envs": self.n_envs},
                    vec_normalize_path=f"{self.env_name}/vecnormalize.pkl",
                    verbose=self.verbose,
                )
            )

    def learn(self, model: BaseAlgorithm) -> None:
        if self.checkpoint is None:
            return super().learn(model)
        remaining = self.n_timesteps - model.num_timesteps
        if remaining <= 0:  # the checkpoint is the run's last step: only the final save is left
            print(f"The checkpoint is at {model.num_timesteps} >= {self.n_timesteps} env steps: nothing to train")
        else:
            # the zoo's learn, counting env steps on from the checkpoint (and in the same TensorBoard run)
            kwargs: dict[str, Any] = {"reset_num_timesteps": False}
            if self.log_interval > -1:
                kwargs["log_interval"] = self.log_interval
            elif self.log_interval < -1:
                kwargs["log_interval"] = None
            if self.callbacks:
                kwargs["callback"] = self.callbacks
            for callback in self.callbacks:
                # calls (vec env steps) counted on from the checkpoint: a run resumed from one taken between
                # evaluations (on SIGUSR1) still evaluates and checkpoints at the env steps of one uninterrupted run
                callback.n_calls = model.num_timesteps // self.n_envs
            try:
                model.learn(remaining, **kwargs)
            except KeyboardInterrupt:  # as the zoo: the model is saved when interrupted
                pass
            finally:
                if self.callbacks:
                    self.callbacks[0].on_training_end()
        model.env.close()
        return None
