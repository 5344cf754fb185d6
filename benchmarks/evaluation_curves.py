"""
Eval-return curves from the evaluation tables a study keeps in git (one row per seed and evaluation:
``seed,[run,]env_steps,mean_return,episode_returns,machine``), when the runs' own folders are not kept. Each table
gives a thin line per seed and a thick line for the mean over its seeds at the env steps that all of them reached;
published returns (``sb3_mbrl.common.reference``) are dotted lines. Where a table has a ``run`` column, each seed's
highest run is drawn (earlier runs of a seed are a record, not a curve).

    python benchmarks/evaluation_curves.py --env HalfCheetah-v5 \\
        --tables "value-guided PCPMPC=results/paper_scale/compare_HalfCheetah-v5_1M/pcpmpc_value_evaluations.csv" \\
                 "PCPMPC=results/paper_scale/compare_HalfCheetah-v5_1M/pcpmpc_evaluations.csv" \\
                 "PPO, EPYC=results/paper_scale/compare_HalfCheetah-v5_1M/ppo_evaluations.csv" \\
        --out results/paper_scale/compare_HalfCheetah-v5_1M/evaluations.png
"""

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sb3_mbrl.common.files import save_figure_atomic
from sb3_mbrl.common.reference import reference_lines

DEFAULT_REFERENCES = ["PCP (paper, ~64k episodes)", "PPO (rl-zoo, 1M steps)"]


def read_table(path: Path) -> dict[int, dict[int, float]]:
    """seed -> {env_steps: mean eval return} of the seed's highest run."""
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows or not {"seed", "env_steps", "mean_return"} <= set(rows[0]):
        raise ValueError(f"{path}: an evaluation table needs the columns seed, env_steps and mean_return")
    last_run: dict[str, int] = {}
    for row in rows:
        last_run[row["seed"]] = max(last_run.get(row["seed"], 0), int(row.get("run") or 0))
    curves: dict[int, dict[int, float]] = {}
    for row in rows:
        if int(row.get("run") or 0) == last_run[row["seed"]]:
            curves.setdefault(int(row["seed"]), {})[int(row["env_steps"])] = float(row["mean_return"])
    return dict(sorted(curves.items()))


def common_mean(curves: dict[int, dict[int, float]]) -> tuple[np.ndarray, np.ndarray]:
    """The mean over seeds at the env steps every seed evaluated: ``(n_common,)`` steps and returns."""
    steps = sorted(set.intersection(*(set(points) for points in curves.values())))
    if not steps:
        raise ValueError(f"seeds {sorted(curves)} have no env steps at which all of them evaluated")
    return np.array(steps), np.array([np.mean([points[step] for points in curves.values()]) for step in steps])


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, help="the env id, for the title and the published returns")
    parser.add_argument("--tables", nargs="+", required=True, help="LABEL=evaluation table (CSV)")
    parser.add_argument("--references", nargs="*", default=DEFAULT_REFERENCES, help="published returns to draw")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args(argv)
    tables = []
    for item in args.tables:
        label, _, path = item.partition("=")
        if not label or not path:
            raise SystemExit(f"--tables: expected LABEL=path.csv, got {item!r}")
        tables.append((label, Path(path)))
    args.tables = tables
    known = reference_lines(args.env)
    unknown = [name for name in args.references if name not in known]
    if unknown:
        raise SystemExit(f"--references: {unknown} not published for {args.env}; choose from {sorted(known)}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    fig, ax = plt.subplots(figsize=(8, 5))
    for index, (label, path) in enumerate(args.tables):
        curves = read_table(path)
        for points in curves.values():
            steps = sorted(points)
            ax.plot(steps, [points[step] for step in steps], "-", color=f"C{index}", linewidth=0.8, alpha=0.45)
        steps, means = common_mean(curves)
        ax.plot(
            steps, means, "o-", color=f"C{index}", markersize=3, linewidth=2, label=f"{label} ({len(curves)} seeds)"
        )
        print(f"{label}: seeds {sorted(curves)}, mean of all seeds at {steps[-1]} env steps: {means[-1]:.1f}")
    known = reference_lines(args.env)
    for index, name in enumerate(args.references):
        ax.axhline(known[name], linestyle=":", color=f"C{index + len(args.tables)}", linewidth=1.2, label=name)
    ax.set(
        xlabel="env steps",
        ylabel="eval return (mean of deterministic episodes)",
        title=f"{args.env}: thin lines one seed each, thick the mean where all seeds evaluated",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    save_figure_atomic(fig, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
