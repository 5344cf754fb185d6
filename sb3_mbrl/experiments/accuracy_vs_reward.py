"""
Model accuracy against reward during learning (paper 3.4, Fig. 6): at every fit of Algorithm 1, the model's error
at H=100 steps on held-out PPO trajectories next to the return of the episodes that model then drives.

    python -m sb3_mbrl.experiments.accuracy_vs_reward --env Swimmer-v5 --seeds 3

Cells (``model_study``): ACP (R=1) and PCP (R=50), each planning with H=``--horizon`` on hyperparams/pcpmpc.yml's
entry for the env, ``--seeds`` seeds, ``--n-timesteps`` env steps each. The errors are measured on the validation
episodes of ``prediction_accuracy``'s PPO dataset: the absolute error of the predicted distance travelled (left, the
paper's left panel) and the state error (right; the paper's right panel is the error on plans of the candidate
distribution, this one is on the PPO trajectories). Writes ``accuracy_vs_reward.csv`` and ``.png`` to ``--out``.
``--jobs N`` runs N cells at a time as Ray tasks (``--ray-address`` on a cluster; ``model_study``).
"""

import argparse
from pathlib import Path

from sb3_mbrl.common.distributed import resources_from
from sb3_mbrl.common.files import save_figure_atomic, write_csv_atomic
from sb3_mbrl.experiments.model_study import add_common_arguments, dataset_for, model_cell, run_cells


def plot(rows: list[dict], path: Path, args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for index, model in enumerate(args.models):
        chosen = [row for row in rows if row["model"] == model]
        for axis, key in zip(axes, ("x_error", "state_error")):
            axis.scatter(
                [row[key] for row in chosen],
                [row["return"] for row in chosen],
                color=f"C{index}",
                label=f"{chosen[0]['label']} ({len({row['seed'] for row in chosen})} seeds)" if chosen else model,
                s=18,
                alpha=0.8,
            )
    axes[0].set(
        xlabel=f"|error| of the distance travelled at H={args.error_horizon} (PPO validation episodes)",
        ylabel="return of the episodes the model drives",
        xscale="log",
        title=f"{args.env}: one dot per fit, {args.n_timesteps} env steps per run",
    )
    axes[1].set(
        xlabel=f"state error at H={args.error_horizon} (squared, units of std)",
        xscale="log",
        ylabel="return",
        title=f"planning horizon {args.horizon}",
    )
    for axis in axes:
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--models", nargs="+", default=["acp", "pcp50"], help="acp, rnn or pcpR")
    parser.add_argument("--horizon", type=int, default=100, help="the planning horizon of every model")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="default results/accuracy_vs_reward/ENV")
    args = parser.parse_args(argv)
    resources = resources_from(args, parser)
    try:
        cells = {
            (model, seed): model_cell(model, args.env, args.horizon, seed, args.n_timesteps)
            for seed in range(args.first_seed, args.first_seed + args.seeds)
            for model in args.models
        }
    except ValueError as error:
        parser.error(str(error))
    args.out = args.out or Path("results/accuracy_vs_reward") / args.env
    args.out.mkdir(parents=True, exist_ok=True)
    dataset = dataset_for(args)
    rows = []
    # cheapest first: network applications per plan, ceil(H / R)
    order = sorted(cells, key=lambda key: (-(-args.horizon // cells[key].plan_range), key[1]))
    models = {cells[key]: key for key in order}
    records = run_cells(
        [cells[key] for key in order],
        args.log_folder,
        dataset,
        args.error_horizon,
        report=args.report,
        resources=resources,
    )
    for cell, record in records:
        model, seed = models[cell]
        rows += [{"model": model, "label": cell.label, "seed": seed, **row} for row in record["rows"]]
        rows.sort(
            key=lambda row: (order.index((row["model"], row["seed"])), row["fit"])
        )  # whatever order they finished
        fields = ["model", "label", "seed", "fit", "env_steps", "x_error", "state_error", "return", "n_episodes"]
        write_csv_atomic(args.out / "accuracy_vs_reward.csv", rows, fields)
        plot(rows, args.out / "accuracy_vs_reward.png", args)
    print(f"wrote {args.out}/accuracy_vs_reward.csv and .png ({len(rows)} fits)")
    return rows


if __name__ == "__main__":
    main()
