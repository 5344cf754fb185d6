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


def write_rows(path: str | Path, rows: list[dict]) -> None:
    """Write ``rows`` (dicts with the same keys) as a CSV file and say where."""
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")
