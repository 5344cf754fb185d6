"""
A finished value-guided run's planner at other actor regularizations, beside its actor alone: loads each seed's
final model from a ``sb3_mbrl.compare`` log folder, sets ``actor_regularization`` (lambda: each plan's score loses
lambda x the mean squared distance of its first action from the actor's) to each ``--lambdas`` value and evaluates the
planner on the compare protocol (``--eval-episodes`` deterministic episodes on the run's saved test envs, one per
episode), then the actor alone (``model.actor_model``, no planning). Nothing is trained: the model, its value and its
actor are the run's; only the planner's objective changes. Writes ``actor_regularization.csv`` (each episode's
return) and ``actor_regularization.png`` to ``--out`` (``--replot`` redraws the figure from that CSV). ``--model``
evaluates another model of one seed's run instead of its final one (a checkpoint's ``model.zip``), ``--name`` the
files' name; ``--series`` draws such CSVs of one seed's checkpoints over training (each setting's return against env
steps) into ``--out``/``--name``.png.

    python benchmarks/actor_regularization.py --env HalfCheetah-v5 -f logs/compare_hc_1m --seeds 1 2 \
        --lambdas 0 3 10 30 100 300 1000 --out results/paper_scale/compare_HalfCheetah-v5_1M
    python benchmarks/actor_regularization.py --env HalfCheetah-v5 --out results/paper_scale/compare_HalfCheetah-v5_1M \
        --series results/paper_scale/compare_HalfCheetah-v5_1M/actor_regularization_seed0_*k.csv \
        --name actor_regularization_seed0
"""

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_rows

from sb3_mbrl.common.files import save_figure_atomic
from sb3_mbrl.compare import finished, run_dir, saved_env_returns
from sb3_mbrl.zoo import MPC_ALGOS


def read_rows(path: Path) -> list[dict]:
    """The rows of an ``actor_regularization.csv``, numbers as numbers (the actor alone's lambda stays "")."""
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    for row in rows:
        row["seed"], row["env_steps"] = int(row["seed"]), int(row["env_steps"])
        row["mean_return"], row["trained_with"] = float(row["mean_return"]), float(row["trained_with"])
        row["actor_regularization"] = float(row["actor_regularization"]) if row["actor_regularization"] else ""
    return rows


def finish(fig, ax, path: Path, xlabel: str, title: str, n_episodes: int) -> None:
    """Label, legend and grid the figure, and write it to ``path`` (atomically)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"mean return, {n_episodes} episodes")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure_atomic(fig, path)
    print(f"wrote {path}")


def draw(rows: list[dict], path: Path, env_id: str, n_episodes: int) -> None:
    """Mean return against the planner's lambda, one line per seed, its actor alone dashed."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for index, seed in enumerate(dict.fromkeys(row["seed"] for row in rows)):
        color = f"C{index}"
        mine = [row for row in rows if row["seed"] == seed]
        planner = [row for row in mine if row["actor_regularization"] != ""]
        ax.plot(
            [row["actor_regularization"] for row in planner],
            [row["mean_return"] for row in planner],
            "o-",
            color=color,
            label=f"seed {seed}: planner",
        )
        actor = next(row for row in mine if row["actor_regularization"] == "")
        ax.axhline(actor["mean_return"], color=color, linestyle="--", label=f"seed {seed}: actor alone")
    ax.axvline(rows[0]["trained_with"], color="gray", linestyle=":", label="lambda trained with")
    ax.set_xscale("symlog", linthresh=1.0)  # lambda 0 included
    ax.set_xlim(-0.3, 1.5 * max(row["actor_regularization"] or 0.0 for row in rows))
    title = f"{env_id}: one run per seed, {rows[0]['env_steps']:,} env steps"
    finish(fig, ax, path, "actor_regularization (lambda) at evaluation", title, n_episodes)


def draw_series(rows: list[dict], path: Path, env_id: str, n_episodes: int) -> None:
    """One seed's checkpoints: each setting's mean return against env steps (the actor alone dashed)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for index, setting in enumerate(dict.fromkeys(row["setting"] for row in rows)):
        mine = sorted((row for row in rows if row["setting"] == setting), key=lambda row: row["env_steps"])
        value = mine[0]["actor_regularization"]
        if value == "":
            style, color, label = "s--", "black", "actor alone"
        else:
            trained = " (trained with)" if value == mine[0]["trained_with"] else ""
            style, color, label = "o-", f"C{index}", f"planner, lambda {value:g}{trained}"
        ax.plot(
            [row["env_steps"] for row in mine], [row["mean_return"] for row in mine], style, color=color, label=label
        )
    title = f"{env_id}: seed {rows[0]['seed']}'s checkpoints at other lambdas"
    finish(fig, ax, path, "env steps (the run's checkpoint)", title, n_episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("-f", "--log-folder", type=Path, help="the compare run's -f folder")
    parser.add_argument("--algo", default="pcpmpc_value", help="the compare entry of the value-guided runs")
    parser.add_argument("--seeds", type=int, nargs="+")
    parser.add_argument("--lambdas", type=float, nargs="+")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--model", type=Path, help="a model of the (one) seed's run to evaluate instead of its final")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--name", default="actor_regularization", help="the CSV's and PNG's name in --out")
    drawing = parser.add_mutually_exclusive_group()  # the two ways to draw without evaluating
    drawing.add_argument("--replot", action="store_true", help="evaluate nothing: redraw --out's CSV")
    drawing.add_argument(
        "--series",
        nargs="+",
        type=Path,
        metavar="CSV",
        help="evaluate nothing: draw these CSVs (one seed's checkpoints)",
    )
    args = parser.parse_args()
    if args.series:
        missing = [str(path) for path in args.series if not path.is_file()]
        if missing:
            parser.error(f"--series: no such CSV: {', '.join(missing)}")
        rows = [row for path in args.series for row in read_rows(path)]
        seeds = sorted({row["seed"] for row in rows})
        if len(seeds) != 1:
            parser.error(f"--series draws one seed's checkpoints, these CSVs hold seeds {seeds}")
        draw_series(rows, args.out / f"{args.name}.png", args.env, args.eval_episodes)
        return
    if args.replot:
        draw(
            read_rows(args.out / f"{args.name}.csv"),
            args.out / f"{args.name}.png",
            args.env,
            args.eval_episodes,
        )
        return
    missing = [name for name in ("log_folder", "seeds", "lambdas") if not getattr(args, name)]
    if missing:
        parser.error(
            f"give {', '.join('--' + name.replace('_', '-') for name in missing)} (or --replot or --series to draw only)"
        )
    if any(value < 0 for value in args.lambdas):
        parser.error(f"--lambdas must be >= 0, got {args.lambdas}")
    if args.model is not None and len(args.seeds) != 1:
        parser.error(f"--model is one seed's model: give one --seeds, got {args.seeds}")
    th.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in args.seeds:
        folder = run_dir(args.log_folder, args.algo, args.env, seed)
        if args.model is None and not finished(folder, args.env):
            raise SystemExit(f"{folder}: no finished run (its final model and wall_clock.json); or give --model")
        if not (folder / args.env).is_dir():
            raise SystemExit(f"{folder}: no zoo run (its {args.env}/ settings folder)")
        model = MPC_ALGOS[args.algo].load(args.model or folder / f"{args.env}.zip", device="cpu")
        if model.actor_model is None:
            raise SystemExit(f"{folder}: not a value-guided run with an actor (terminal_value 'sac' or 'td3')")
        trained = model.policy.actor_regularization
        settings = [(f"planner, lambda {value:g}", value) for value in args.lambdas] + [("actor alone", None)]
        for setting, value in settings:
            if value is not None:
                model.policy.actor_regularization = value
            acting = model.actor_model if value is None else model
            # one env per episode, as the compare protocol's --n-eval-envs default
            returns = saved_env_returns(acting, folder, args.env, args.eval_episodes, args.eval_episodes, seed)
            rows.append(
                {
                    "seed": seed,
                    "env_steps": model.num_timesteps,
                    "setting": setting,
                    "actor_regularization": "" if value is None else value,
                    "trained_with": trained,
                    "mean_return": round(float(np.mean(returns)), 1),
                    "episode_returns": " ".join(f"{r:.1f}" for r in returns),
                }
            )
            print(
                f"seed {seed} at {model.num_timesteps} env steps, {setting}: {rows[-1]['mean_return']:,.1f} "
                f"({rows[-1]['episode_returns']})",
                flush=True,
            )
    write_rows(args.out / f"{args.name}.csv", rows)
    draw(rows, args.out / f"{args.name}.png", args.env, args.eval_episodes)


if __name__ == "__main__":
    main()
