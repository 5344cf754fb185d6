"""PCPMPC and PETS as rl-baselines3-zoo algorithms: registration, hyperparameter files and the optuna samplers."""

import sys
from importlib.resources import files
from pathlib import Path
from typing import Any

from sb3_mbrl.common.mpc_algorithm import MPCAlgorithm
from sb3_mbrl.pcpmpc import PCPMPC
from sb3_mbrl.pets import PETS

ALGO_NAME = "pcpmpc"
# PCPMPC with a learned terminal value: its own hyperparameter file (hyperparams/pcpmpc_value.yml) and search space
VALUE_ALGO_NAME = "pcpmpc_value"
# --algo name -> the package's algorithms, added to the zoo's ALGOS
MPC_ALGOS: dict[str, type[MPCAlgorithm]] = {ALGO_NAME: PCPMPC, "pets": PETS, VALUE_ALGO_NAME: PCPMPC}


def hyperparams_dir() -> Path:
    """
    The project's ``hyperparams/``: the one beside this code in a source checkout (also when it is imported from
    ``PYTHONPATH`` without being installed), else the installed package ``sb3_mbrl.hyperparams``.
    """
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / "setup.py").is_file() and (checkout / "hyperparams").is_dir():
        return checkout / "hyperparams"
    return Path(str(files("sb3_mbrl.hyperparams")))


# keys of a zoo entry that are about the harness, not the model
HARNESS_KEYS = ("policy", "n_timesteps", "n_envs", "env_wrapper", "normalize", "frame_stack", "callback")


def model_kwargs(entry: dict[str, Any]) -> dict[str, Any]:
    """
    The model's keyword arguments in a zoo entry (``hyperparams/*.yml``), with a ``policy_kwargs`` string evaluated
    as the zoo's ``ExperimentManager`` evaluates it (in its module's namespace: ``nn``, ``dict``...).
    """
    from rl_zoo3 import exp_manager

    kwargs = {key: value for key, value in entry.items() if key not in HARNESS_KEYS}
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = eval(kwargs["policy_kwargs"], vars(exp_manager))
    return kwargs


def sample_pcpmpc_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna search space of PCPMPC for the zoo's ``-optimize``: model range, horizon, planner and fit settings."""
    horizon = trial.suggest_categorical("horizon", [20, 50, 100])
    # optuna's categorical choices must not depend on other parameters: R is capped at H instead
    plan_range = min(trial.suggest_categorical("plan_range", [5, 10, 25, 50]), horizon)
    return {
        "horizon": horizon,
        "plan_range": plan_range,
        "planner": trial.suggest_categorical("planner", ["cem", "icem"]),
        "n_candidates": trial.suggest_categorical("n_candidates", [25, 50, 100]),
        "cem_iterations": trial.suggest_int("cem_iterations", 2, 5),
        "candidate_std": trial.suggest_float("candidate_std", 0.1, 1.0, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
    }


def sample_pets_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna search space of PETS for the zoo's ``-optimize``: horizon, particles, planner and fit settings."""
    return {
        "horizon": trial.suggest_categorical("horizon", [15, 30, 50]),
        "n_particles": trial.suggest_categorical("n_particles", [5, 10, 20]),
        "propagation": trial.suggest_categorical("propagation", ["ts_inf", "ts_1"]),
        "planner": trial.suggest_categorical("planner", ["cem", "icem"]),
        "n_candidates": trial.suggest_categorical("n_candidates", [25, 50, 100]),
        "cem_iterations": trial.suggest_int("cem_iterations", 2, 5),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
    }


def sample_pcpmpc_value_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Optuna search space of PCPMPC with a terminal value (``--algo pcpmpc_value``): the value learner and its
    discount, short plans (the value sees past them), the actor's guidance, the planner and the model's fit.
    """
    horizon = trial.suggest_categorical("horizon", [5, 10, 20, 50])
    plan_range = min(trial.suggest_categorical("plan_range", [1, 5, 10, 25]), horizon)
    terminal_value = trial.suggest_categorical("terminal_value", ["sac", "td3", "td"])
    value_kwargs = {
        "gamma": trial.suggest_categorical("gamma", [0.95, 0.98, 0.99, 0.995, 0.999]),
        "learning_rate": trial.suggest_float("value_learning_rate", 1e-4, 1e-3, log=True),
    }
    params = {
        "horizon": horizon,
        "plan_range": plan_range,
        "planner": trial.suggest_categorical("planner", ["cem", "icem"]),
        "n_candidates": trial.suggest_categorical("n_candidates", [25, 50, 100]),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "terminal_value": terminal_value,
        "value_kwargs": value_kwargs,
        "value_updates_per_step": trial.suggest_categorical("value_updates_per_step", [0.25, 0.5, 1.0]),
    }
    if terminal_value == "td":
        value_kwargs["n_steps"] = trial.suggest_categorical("n_steps", [1, 5, 10, 20])
        params["n_actor_plans"] = 0
    else:
        params["n_actor_plans"] = trial.suggest_categorical("n_actor_plans", [0, 1, 4])
        # lambda against a plan's lead over the median candidate (about 8 on HalfCheetah and Swimmer,
        # benchmarks/plan_scores.py): 10 costs the winning plan about a third of its lead
        params["actor_regularization"] = trial.suggest_categorical("actor_regularization", [0.0, 1.0, 3.0, 10.0, 30.0])
    return params


SAMPLERS = {ALGO_NAME: sample_pcpmpc_params, "pets": sample_pets_params, VALUE_ALGO_NAME: sample_pcpmpc_value_params}


def register() -> None:
    """Add PCPMPC and PETS to the zoo's ``ALGOS`` and optuna samplers (before the zoo parses ``--algo``)."""
    from rl_zoo3 import hyperparams_opt, utils

    utils.ALGOS.update(MPC_ALGOS)
    hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)


CONFIG_FLAGS = ("-conf", "--conf-file")


def option_value(argv: list[str], *flags: str) -> str | None:
    """The value given to the first of ``flags`` in ``argv`` (``--flag value`` or ``--flag=value``), or None."""
    for index, arg in enumerate(argv):
        if arg in flags and index + 1 < len(argv):
            return argv[index + 1]
        name, equals, value = arg.partition("=")
        if equals and name in flags:
            return value
    return None


def with_project_config(argv: list[str]) -> list[str]:
    """``argv`` with ``--conf-file hyperparams/<algo>.yml`` of this project unless the user gave ``-conf``."""
    if option_value(argv, *CONFIG_FLAGS) is not None:
        return argv
    algo = option_value(argv, "--algo") or "ppo"  # the zoo's default algo
    config = hyperparams_dir() / f"{algo}.yml"
    return [*argv, "--conf-file", str(config)] if config.exists() else argv


def check_config(path: str | Path) -> None:
    """A hyperparameter file's top-level keys must be env ids Gymnasium knows (or the zoo's ``default``/``atari``)."""
    import difflib

    import gymnasium as gym
    import yaml

    with open(path) as file:
        entries = yaml.safe_load(file) or {}
    for key in entries:
        if key not in ("default", "atari") and key not in gym.registry:
            close = difflib.get_close_matches(key, list(gym.registry), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"{path}: unknown env id {key!r}{hint}; keys are env ids, 'default' or 'atari'")


def shared_study_storage(argv: list[str]) -> str | None:
    """The ``--storage`` of an ``-optimize`` command line (a study several workers may share), else None."""
    optimizing = any(arg in ("-optimize", "--optimize-hyperparameters") for arg in argv)
    return option_value(argv, "--storage") if optimizing else None


def check_shared_study(argv: list[str]) -> None:
    """
    ``-optimize`` workers of one study (``--storage``): the zoo seeds the optuna sampler with ``--seed``, so workers
    given the same seed sample the same hyperparameters; warn (each needs its own ``--seed``, or none: a random one).
    """
    import warnings

    if shared_study_storage(argv) is not None and option_value(argv, "--seed") is not None:
        warnings.warn(
            f"-optimize with --storage and --seed {option_value(argv, '--seed')}: every worker of a shared study "
            "needs its own --seed (or none), else the workers sample the same hyperparameters",
            stacklevel=2,
        )


def prepare_shared_storage(argv: list[str], attempts: int = 20) -> None:
    """
    Create the tables of an ``-optimize`` run's RDB ``--storage`` (``sqlite:///...``, ``postgresql://...``) before
    the zoo opens it: workers started together on a new database otherwise race to create them and all but one
    fail (``UNIQUE constraint failed: alembic_version``). A journal file (``--storage path.log``) needs nothing.
    """
    import random
    import time

    storage = shared_study_storage(argv)
    if storage is None or storage.endswith(".log"):
        return
    import optuna
    import sqlalchemy.exc

    for attempt in range(attempts):
        try:
            optuna.storages.RDBStorage(storage)
            return
        except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.OperationalError):  # another worker is creating them
            if attempt == attempts - 1:
                raise
            time.sleep(0.2 + random.random())


def run(entry_point, project_config: bool = True) -> None:
    """
    Run a zoo command line (``rl_zoo3.train.train``, ``rl_zoo3.enjoy.enjoy``) with PCPMPC and PETS registered, and for
    training with this project's hyperparameter file (``enjoy`` reads the one saved with the run).
    """
    register()
    check_shared_study(sys.argv[1:])
    prepare_shared_storage(sys.argv[1:])
    if project_config:
        sys.argv = [sys.argv[0], *with_project_config(sys.argv[1:])]
        config = option_value(sys.argv[1:], *CONFIG_FLAGS)
        if config is not None and config.endswith((".yml", ".yaml")):
            check_config(config)
    entry_point()


def run_train() -> None:
    """
    ``python -m sb3_mbrl.train``: the zoo's ``train`` (see ``run``) whose runs can keep a checkpoint
    (``--checkpoint-freq``) and continue from it (``--resume``): ``sb3_mbrl.experiment``.
    """
    import functools

    import rl_zoo3.train

    from sb3_mbrl.experiment import ResumableExperimentManager, resume_options

    options, rest = resume_options(sys.argv[1:])
    sys.argv = [sys.argv[0], *rest]
    rl_zoo3.train.ExperimentManager = functools.partial(
        ResumableExperimentManager, checkpoint_freq=options.checkpoint_freq, resume=options.resume
    )
    run(rl_zoo3.train.train)
