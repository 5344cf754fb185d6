"""
How many epochs a fit is worth: models (zoo hyperparameter entries) fitted from scratch on the dataset D of a finished
run, with the held-out errors after every epoch (loss, state error, H-step return error), as CSV and PNG. What
``n_epochs`` and ``early_stopping_patience`` should be follows from where the held-out curves flatten.

    python benchmarks/fit_schedule.py --env HalfCheetah-v5 --dataset .../replay_buffer.pkl \\
        --configs pcp=hyperparams/pcpmpc.yml ensemble=benchmarks/conf/pcpmpc_ensemble/pcpmpc.yml --epochs 30
"""

import argparse
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from common import add_dataset_arguments, model_on_dataset, parse_dataset_arguments, write_rows  # noqa: E402

from sb3_mbrl.common.files import save_figure_atomic  # noqa: E402

METRICS = ("val_state_error", "val_horizon_return_error")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataset_arguments(parser, epochs=30, out="results/fit_schedule")
    args = parse_dataset_arguments(parser)
    rows = []
    for label, config in args.configs:
        model = model_on_dataset(config, args, n_epochs=1)
        start = time.perf_counter()
        for epoch in range(1, args.epochs + 1):
            # one epoch per call; the normalisers are refitted on the same D each time (the same statistics)
            loss = model.fit_predictor()[-1]
            errors = model.validation_errors() or {}
            row = {"config": label, "epoch": epoch, "train_loss": round(loss, 5), "val_loss": errors.get("val_loss")}
            row.update({metric: errors.get(metric) for metric in METRICS})
            row["wall_s"] = round(time.perf_counter() - start, 1)
            print(row, flush=True)
            rows.append(row)
        write_rows(args.out / f"{args.env}.csv", rows)
    fig, axes = plt.subplots(1, len(METRICS), figsize=(11, 4))
    for index, label in enumerate(dict.fromkeys(row["config"] for row in rows)):
        mine = [row for row in rows if row["config"] == label]
        for ax, metric in zip(axes, METRICS):
            ax.plot([row["epoch"] for row in mine], [row[metric] for row in mine], "o-", color=f"C{index}", label=label)
    for ax, metric in zip(axes, METRICS):
        ax.set(xlabel="epochs over D", ylabel=f"held-out {metric}", title=f"{args.env}: {metric}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, args.out / f"{args.env}.png")
    print(f"wrote {args.out / f'{args.env}.png'}")


if __name__ == "__main__":
    main()
