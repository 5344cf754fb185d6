"""
Return against planning horizon for models of several ranges, learned online (paper 3.1, Fig. 3), reduced.

    python -m sb3_mbrl.experiments.range_horizon --env Swimmer-v5 --ranges 1 10 25 50 --horizons 20 60 100 150

Each (R, H) cell (``model_study``) is a PCPMPC run with f_R planning over H steps (the intermediate variant, paper
2.2.1, where R does not divide H) on hyperparams/pcpmpc.yml's entry for the env, ``--n-timesteps`` env steps, one
seed; its return is that of the episodes collected after the last fit. Cells are kept and reused (also those of
``accuracy_vs_reward``), cheapest first (the ACP's cost grows with H); the CSV and PNG are rewritten after each.
``--jobs N`` runs N cells at a time as Ray tasks (``--ray-address`` on a cluster; ``model_study``).
"""

import argparse
from pathlib import Path

from sb3_mbrl.common.distributed import resources_from
from sb3_mbrl.common.files import save_figure_atomic, write_csv_atomic
from sb3_mbrl.experiments.model_study import Cell, add_common_arguments, dataset_for, run_cells


def plot(rows: list[dict], path: Path, args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axis = plt.subplots(figsize=(6.5, 4.5))
    for index, plan_range in enumerate(args.ranges):
        chosen = sorted((row["horizon"], row["return"]) for row in rows if row["range"] == plan_range)
        if chosen:
            label = "ACP (R=1)" if plan_range == 1 else f"PCP (R={plan_range})"
            axis.plot(*zip(*chosen), "o-", color=f"C{index}", label=label)
    axis.set(
        xlabel="planning horizon H",
        ylabel="return after the budget (episodes after the last fit)",
        title=f"{args.env}: {args.n_timesteps} env steps per cell, seed {args.seed}",
    )
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(parser)
    parser.add_argument("--ranges", type=int, nargs="+", default=[1, 10, 25, 50])
    parser.add_argument("--horizons", type=int, nargs="+", default=[20, 60, 100, 150])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="default results/range_horizon/ENV")
    args = parser.parse_args(argv)
    resources = resources_from(args, parser)
    for name in ("ranges", "horizons"):
        if min(getattr(args, name)) < 1:
            parser.error(f"--{name} must all be >= 1, got {getattr(args, name)}")
    args.out = args.out or Path("results/range_horizon") / args.env
    args.out.mkdir(parents=True, exist_ok=True)
    dataset = dataset_for(args)
    # cheapest first: network applications per plan, ceil(H / R)
    grid = sorted(((r, h) for r in args.ranges for h in args.horizons), key=lambda rh: (-(-rh[1] // rh[0]), rh))
    cells = [Cell(args.env, "pcp", plan_range, horizon, args.seed, args.n_timesteps) for plan_range, horizon in grid]
    rows = []
    records = run_cells(cells, args.log_folder, dataset, args.error_horizon, report=args.report, resources=resources)
    for cell, record in records:
        plan_range, horizon = cell.plan_range, cell.horizon
        last = record["rows"][-1] if record["rows"] else {}
        rows.append(
            {
                "range": plan_range,
                "horizon": horizon,
                "return": record["final_return"],
                "x_error": last.get("x_error"),
                "state_error": last.get("state_error"),
                "fits": len(record["rows"]),
                "wall_min": record["wall_s"] / 60,
            }
        )
        rows.sort(key=lambda row: grid.index((row["range"], row["horizon"])))  # whatever order they finished in
        write_csv_atomic(args.out / "range_horizon.csv", rows)
        plot(rows, args.out / "range_horizon.png", args)
    print(f"wrote {args.out}/range_horizon.csv and .png ({len(rows)} cells)")
    return rows


if __name__ == "__main__":
    main()
