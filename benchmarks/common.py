"""Command-line pieces shared by the benchmark scripts."""

import argparse
import ast


def add_hyperparams_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-p", "--hyperparams", nargs="*", default=[], help="PCPMPC overrides, key=python_literal")


def parse_hyperparams(items: list[str]) -> dict:
    """``["plan_range=5", "policy_kwargs={'net_arch': [64]}"]`` -> keyword arguments of PCPMPC."""
    return {key: ast.literal_eval(value) for key, _, value in (item.partition("=") for item in items)}
