"""Command-line pieces shared by the benchmark scripts."""

import argparse
import ast
import csv
from pathlib import Path


def add_hyperparams_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-p", "--hyperparams", nargs="*", default=[], help="PCPMPC overrides, key=python_literal")


def parse_hyperparams(items: list[str]) -> dict:
    """``["plan_range=5", "policy_kwargs={'net_arch': [64]}"]`` -> keyword arguments of PCPMPC."""
    return {key: ast.literal_eval(value) for key, _, value in (item.partition("=") for item in items)}


def model_from_config(config: str | Path, env_id: str, **overrides):
    """A PCPMPC built from the ``env_id`` entry of a zoo hyperparameter file, with ``overrides`` on top."""
    import yaml

    from sb3_mbrl import PCPMPC
    from sb3_mbrl.zoo import model_kwargs

    with open(config) as file:
        entries = yaml.safe_load(file)
    if env_id not in entries:
        raise ValueError(f"{config} has no {env_id} entry (it has {sorted(entries)})")
    kwargs = model_kwargs(entries[env_id])
    policy_kwargs = {**kwargs.pop("policy_kwargs", {}), **overrides.pop("policy_kwargs", {})}
    return PCPMPC(env=env_id, **{**kwargs, **overrides}, policy_kwargs=policy_kwargs)


def write_rows(path: str | Path, rows: list[dict]) -> None:
    """Write ``rows`` (dicts with the same keys) as a CSV file and say where."""
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")
