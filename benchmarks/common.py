"""Command-line pieces shared by the benchmark scripts."""

import argparse
import ast
import csv
import time
from pathlib import Path


def add_hyperparams_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-p", "--hyperparams", nargs="*", default=[], help="PCPMPC overrides, key=python_literal")


def parse_hyperparams(items: list[str]) -> dict:
    """``["plan_range=5", "policy_kwargs={'net_arch': [64]}"]`` -> keyword arguments of PCPMPC."""
    return {key: ast.literal_eval(value) for key, _, value in (item.partition("=") for item in items)}


def config_entry(config: str | Path, env_id: str) -> dict:
    """The model's keyword arguments in the ``env_id`` entry of a zoo hyperparameter file."""
    import yaml

    from sb3_mbrl.zoo import model_kwargs

    with open(config) as file:
        entries = yaml.safe_load(file)
    if env_id not in entries:
        raise ValueError(f"{config} has no {env_id} entry (it has {sorted(entries)})")
    kwargs = model_kwargs(entries[env_id])
    kwargs.pop("n_timesteps", None)
    return kwargs


def model_from_config(config: str | Path, env_id: str, algorithm=None, env=None, **overrides):
    """
    An MPC algorithm (default PCPMPC) built from the ``env_id`` entry of a zoo hyperparameter file, on ``env``
    (default: ``env_id``), with ``overrides`` on top (``policy_kwargs`` merged).
    """
    from sb3_mbrl import PCPMPC

    kwargs = config_entry(config, env_id)
    policy_kwargs = {**kwargs.pop("policy_kwargs", {}), **overrides.pop("policy_kwargs", {})}
    algorithm = algorithm or PCPMPC
    return algorithm(env=env or env_id, **{**kwargs, **overrides}, policy_kwargs=policy_kwargs)


def add_dataset_arguments(parser: argparse.ArgumentParser, epochs: int, out: str) -> None:
    """The options of a study of models fitted on one run's dataset (``exploitation_gap.py``, ``fit_schedule.py``)."""
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--dataset", type=Path, required=True, help="a TrajectoryBuffer .pkl (save_replay_buffer)")
    parser.add_argument("--configs", nargs="+", required=True, help="LABEL=hyperparameter file with an --env entry")
    parser.add_argument("--epochs", type=int, default=epochs)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path(out))


def parse_dataset_arguments(parser: argparse.ArgumentParser) -> argparse.Namespace:
    """Parse them, set torch's threads, make ``--out``; ``args.configs`` becomes ``[(label, path), ...]``."""
    import torch as th

    args = parser.parse_args()
    th.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    args.configs = [(label, Path(config)) for label, _, config in (item.partition("=") for item in args.configs)]
    return args


def model_on_dataset(config: Path, args: argparse.Namespace, **overrides):
    """``model_from_config`` for ``args.env`` and ``args.seed``, with ``args.dataset`` as its D and a silent logger."""
    from stable_baselines3.common.logger import configure

    model = model_from_config(config, args.env, seed=args.seed, **overrides)
    model.load_replay_buffer(args.dataset)
    model.set_logger(configure(None, []))
    return model


def write_rows(path: str | Path, rows: list[dict]) -> None:
    """Write ``rows`` (dicts with the same keys) as a CSV file and say where."""
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")


def timed(fn, repeats: int, budget_s: float = 20.0, statistic=min) -> float:
    """``statistic`` (min, or np.median) of the wall seconds of ``fn()`` over up to ``repeats`` runs after a warm-up
    (at least one run; stops after ``budget_s``)."""
    fn()
    times, started = [], time.perf_counter()
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
        if time.perf_counter() - started > budget_s:
            break
    return float(statistic(times))
