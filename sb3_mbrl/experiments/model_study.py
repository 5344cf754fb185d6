"""
Learned-model cells shared by the model study's online experiments (``accuracy_vs_reward``, Fig. 6, and
``range_horizon``, Fig. 3): one cell is one PCPMPC run (predictor, R, H, seed, budget) on hyperparams/pcpmpc.yml's
entry for the env with R and H replaced, which records at every fit of Algorithm 1

- the model's errors at ``error_horizon`` steps on the validation episodes of the fixed PPO dataset
  (``ppo_dataset``): the absolute error of the predicted distance travelled and the state error, and
- the return of the episodes collected right after that fit, with the policy that model drives (all envs run one
  episode each per iteration).

A finished cell is written to ``<folder>/cells/<key>.json`` atomically and reused by any experiment that needs it,
so an interrupted experiment loses only the cell in progress and the two experiments share cells.
"""

import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.distributed import Resources, TasksFailed, add_arguments, run_tasks
from sb3_mbrl.common.files import write_atomic
from sb3_mbrl.experiments.ppo_dataset import PPODataset, XProgress, validation_windows
from sb3_mbrl.zoo import hyperparams_dir, model_kwargs


@dataclass(frozen=True)
class Cell:
    """One learned-model run: ``predictor`` ("pcp"; R=1 is the ACP, or "rnn"), R, H, seed and env-step budget."""

    env_id: str
    predictor: str
    plan_range: int
    horizon: int
    seed: int
    n_timesteps: int

    @property
    def key(self) -> str:
        return f"{self.env_id}_{self.predictor}_R{self.plan_range}_H{self.horizon}_seed{self.seed}_{self.n_timesteps}"

    @property
    def label(self) -> str:
        if self.predictor == "rnn":
            return "RNN"
        return "ACP (R=1)" if self.plan_range == 1 else f"PCP (R={self.plan_range})"


class FitErrorCallback(BaseCallback):
    """
    After every fit: the model's errors at ``horizon`` steps on fixed validation windows of the PPO dataset; when
    the episodes collected with that model have ended, their mean return. One row per fit in ``rows``.

    :param windows: ``validation_windows`` of at least ``horizon`` steps
    """

    def __init__(self, windows: tuple, x_progress: XProgress, state_std: np.ndarray, horizon: int):
        super().__init__()
        states, actions, xs = windows
        self.states = th.as_tensor(states[:, 0])
        self.plans = th.as_tensor(actions[:, :horizon])
        self.true_states = th.as_tensor(states[:, horizon])
        self.true_x = xs[:, horizon] - xs[:, 0]
        self.x_progress, self.state_std, self.horizon = x_progress, state_std, horizon
        self.rows: list[dict] = []
        self._returns: list[float] = []
        self._fitted_at_rollout_start = False

    @th.no_grad()
    def _on_rollout_start(self) -> None:
        # the random episodes come before any fit: nothing to measure
        self._fitted_at_rollout_start = self.model._n_updates > 0
        self._returns = []
        if not self._fitted_at_rollout_start:
            return
        predictor = self.model.predictor
        device = predictor._device()
        rollout = predictor.rollout(self.states.to(device), self.plans.to(device))
        predicted_x = self.x_progress(rollout.returns[:, 0].cpu().numpy(), self.plans.numpy())
        predicted_states = rollout.final_states[:, 0].cpu().numpy()
        self.rows.append(
            {
                "fit": len(self.rows) + 1,
                "env_steps": self.model.num_timesteps,
                "x_error": float(np.abs(predicted_x - self.true_x).mean()),
                "state_error": float((((predicted_states - self.true_states.numpy()) / self.state_std) ** 2).mean()),
            }
        )

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done and "episode" in info:
                self._returns.append(float(info["episode"]["r"]))
        return True

    def _on_rollout_end(self) -> None:
        if self._fitted_at_rollout_start and self._returns:
            self.rows[-1]["return"] = float(np.mean(self._returns))
            self.rows[-1]["n_episodes"] = len(self._returns)


def cell_settings(cell: Cell) -> dict:
    """hyperparams/pcpmpc.yml's entry for the env (the package defaults without one), R, H and predictor replaced."""
    entries = yaml.safe_load((hyperparams_dir() / "pcpmpc.yml").read_text())
    entry = entries.get(cell.env_id, entries["default"])
    kwargs = model_kwargs(entry)
    kwargs.update(plan_range=cell.plan_range, horizon=cell.horizon, predictor=cell.predictor)
    return {"n_envs": entry.get("n_envs", 4), "model": kwargs}


# a lock another host holds is alive while its run touches it (every LOCK_HEARTBEAT_SECONDS); stale after this
LOCK_STALE_SECONDS = 300.0
LOCK_HEARTBEAT_SECONDS = 60.0


def _running_elsewhere(lock: Path) -> bool:
    """
    Whether ``lock`` ("host pid") names a live process other than this one (a cell it is running): on this host,
    whether that pid is alive; on another host (a Ray cluster on shared storage), whether the lock was touched in the
    last ``LOCK_STALE_SECONDS``.
    """
    try:
        fields, age = lock.read_text().split(), time.time() - lock.stat().st_mtime
        host, pid = (fields[0], int(fields[1])) if len(fields) == 2 else (socket.gethostname(), int(fields[0]))
    except (FileNotFoundError, ValueError, IndexError):
        return False
    if host != socket.gethostname():
        return age < LOCK_STALE_SECONDS
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return pid != os.getpid()


def run_cell(
    cell: Cell, folder: Path, dataset: PPODataset, error_horizon: int, n_windows: int = 500, threads: int = 1
) -> dict | None:
    """
    The finished cell's record (``rows`` per fit, ``final_return``, ``wall_s``), run now (with ``threads`` torch
    threads) unless it is on disk; None while another process runs it (its ``<key>.running`` names a live process:
    experiments sharing cells never run one twice; a killed run's marker is stale and the cell is run again).
    """
    path = folder / "cells" / f"{cell.key}.json"
    if path.exists():
        return json.loads(path.read_text())
    lock = path.with_suffix(".running")
    if _running_elsewhere(lock):
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(lock, f"{socket.gethostname()} {os.getpid()}")
    done = threading.Event()

    def heartbeat() -> None:
        while not done.wait(LOCK_HEARTBEAT_SECONDS):
            lock.touch()

    threading.Thread(target=heartbeat, daemon=True).start()
    try:
        return _run(cell, path, dataset, error_horizon, n_windows, threads)
    finally:
        done.set()
        lock.unlink(missing_ok=True)


def run_cells(
    cells: list[Cell],
    folder: Path,
    dataset: PPODataset,
    error_horizon: int,
    poll_seconds: float = 30.0,
    report: bool = False,
    resources: Resources = Resources(),
) -> Iterator[tuple[Cell, dict]]:
    """
    Every cell's record: in order with one job, as they finish with ``resources`` on Ray; a cell another process
    runs comes after the rest (waited for). With ``report``, the finished cells only (nothing is run). A failed cell
    is reported after the others (``SystemExit``), and runs again on the next call.
    """
    if report:
        for cell in cells:
            path = folder / "cells" / f"{cell.key}.json"
            if path.exists():
                yield cell, json.loads(path.read_text())
        return
    pending, failed, folder = list(cells), None, folder.resolve()  # absolute: Ray workers have their own cwd
    shared = {"folder": folder, "dataset": dataset, "error_horizon": error_horizon, "threads": resources.cpus_per_task}
    while pending:
        path = {cell: folder / "cells" / f"{cell.key}.json" for cell in pending}
        finished = [cell for cell in pending if path[cell].exists()]
        for cell in finished:  # the finished ones first (the callers order their rows by cell)
            yield cell, json.loads(path[cell].read_text())
        done = set(finished)
        free = [
            cell for cell in pending if cell not in done and not _running_elsewhere(path[cell].with_suffix(".running"))
        ]
        try:
            for cell, record in run_tasks(run_cell, free, resources, lambda cell: cell.key, shared, desc="cells"):
                if record is not None:  # None: another process took it meanwhile
                    if not path[cell].exists():  # run on a node without this folder: kept here
                        write_atomic(path[cell], json.dumps(record, indent=1))
                    done.add(cell)
                    yield cell, record
        except TasksFailed as error:
            failed = error
            done |= set(error.tasks)  # not waited for: reported at the end, run again on the next call
        pending = [cell for cell in pending if cell not in done]
        if pending:
            print(f"{', '.join(cell.key for cell in pending)}: running in another process, waited for", flush=True)
            time.sleep(poll_seconds)
    if failed is not None:
        raise SystemExit(str(failed))


def _run(cell: Cell, path: Path, dataset: PPODataset, error_horizon: int, n_windows: int, threads: int) -> dict:
    th.set_num_threads(threads)
    settings = cell_settings(cell)
    windows = validation_windows(dataset, error_horizon, n_windows, np.random.default_rng(1))
    state_std = np.clip(dataset.buffer.states().std(axis=0), 1e-6, None)
    callback = FitErrorCallback(windows, XProgress(cell.env_id), state_std, error_horizon)
    env = make_vec_env(cell.env_id, n_envs=settings["n_envs"], seed=cell.seed)
    model = PCPMPC(env=env, seed=cell.seed, **settings["model"])
    model.set_logger(configure(None, []))
    print(f"{cell.key}: {settings}", flush=True)
    start = time.perf_counter()
    model.learn(cell.n_timesteps, callback=callback)
    rows = [row for row in callback.rows if "return" in row]
    record = {
        "cell": asdict(cell),
        "settings": {key: str(value) for key, value in settings["model"].items()},
        "error_horizon": error_horizon,
        "rows": rows,
        # the return after the budget: the episodes collected after the last complete fit
        "final_return": rows[-1]["return"] if rows else None,
        "wall_s": time.perf_counter() - start,
    }
    write_atomic(path, json.dumps(record, indent=1))
    print(f"{cell.key}: final return {record['final_return']}, {record['wall_s'] / 60:.1f} min", flush=True)
    return record


def model_cell(name: str, env_id: str, horizon: int, seed: int, n_timesteps: int) -> Cell:
    """The cell of a model name of the study (``acp``, ``rnn``, ``pcpR``) at horizon H."""
    if name in ("acp", "rnn"):
        return Cell(env_id, "pcp" if name == "acp" else "rnn", 1, horizon, seed, n_timesteps)
    if not (name.startswith("pcp") and name[3:].isdigit() and int(name[3:]) >= 1):
        raise ValueError(f"model {name!r} is not acp, rnn or pcpR (R an int, e.g. pcp50)")
    return Cell(env_id, "pcp", int(name[3:]), horizon, seed, n_timesteps)


def add_common_arguments(parser) -> None:
    """The options both online experiments take."""
    parser.add_argument("--env", default="Swimmer-v5")
    parser.add_argument("--n-timesteps", type=int, default=20_000, help="env steps per cell (random episodes included)")
    parser.add_argument("--error-horizon", type=int, default=100, help="steps ahead of the errors (paper Fig. 6: 100)")
    parser.add_argument(
        "--dataset-folder",
        type=Path,
        default=None,
        help="where prediction_accuracy keeps the PPO dataset (default logs/prediction_accuracy/ENV)",
    )
    parser.add_argument("--report", action="store_true", help="run nothing: draw the finished cells under -f")
    add_arguments(parser)
    parser.add_argument(
        "-f",
        "--log-folder",
        type=Path,
        default=Path("logs/model_study"),
        help="cells/ here are shared by accuracy_vs_reward and range_horizon",
    )


def dataset_for(args) -> PPODataset:
    """The PPO dataset of ``prediction_accuracy`` (built with its defaults when not there)."""
    from sb3_mbrl.experiments.ppo_dataset import load_or_build

    folder = args.dataset_folder or Path("logs/prediction_accuracy") / args.env
    folder.mkdir(parents=True, exist_ok=True)
    return load_or_build(folder, args.env)
