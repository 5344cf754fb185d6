"""
Learning curve of PCPMPC: train on an env for a budget of env steps, evaluate periodically with SB3's
``evaluate_policy`` (deterministic), write CSV + PNG and print the numbers.

    python benchmarks/learning_curve.py --env Swimmer-v5 --total-timesteps 200000 --seeds 0 1
    python benchmarks/learning_curve.py --env HalfCheetah-v5 --total-timesteps 100000 -p plan_range=5 horizon=20
    python benchmarks/learning_curve.py --env HalfCheetah-v5 --conf hyperparams/pcpmpc_value.yml -p horizon=5

Resumable: every evaluation also checkpoints the model and its dataset under ``--work-dir``; a rerun skips
finished seeds and continues an interrupted one from its last checkpoint.
"""

import argparse
import csv
import os
import textwrap
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from common import add_hyperparams_argument, config_entry, parse_hyperparams  # noqa: E402

from sb3_mbrl import PCPMPC  # noqa: E402
from sb3_mbrl.common.evaluation import UniformRandomPolicy, evaluate  # noqa: E402
from sb3_mbrl.common.reference import reference_lines  # noqa: E402

FIELDS = [
    "seed",
    "timesteps",
    "episodes",
    "eval_mean",
    "eval_std",
    "wall_s",
    "val_loss",
    "val_state_error",
    "val_horizon_state_error",
    "val_horizon_return_error",
    # with a terminal value: its error against the discounted return earned (held-out episodes of D), and the
    # return of SAC's / TD3's actor acting alone (the same evaluation episodes)
    "value_bias",
    "value_abs_error",
    "value_relative_error",
    "actor_eval_mean",
]


class EvalCheckpointCallback(BaseCallback):
    """Every ``eval_freq`` env steps: evaluate, append a CSV row, checkpoint model + dataset (atomically)."""

    def __init__(self, eval_env, eval_freq: int, n_eval_episodes: int, csv_path: Path, checkpoint: Path, seed: int):
        super().__init__()
        self.eval_env, self.eval_freq, self.n_eval_episodes = eval_env, eval_freq, n_eval_episodes
        self.csv_path, self.checkpoint, self.seed = csv_path, checkpoint, seed
        self.wall_offset = 0.0

    def _on_training_start(self) -> None:
        self.next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        self.started = time.time()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            self.next_eval += self.eval_freq
            self.evaluate_and_checkpoint()
        return True

    def evaluate_and_checkpoint(self) -> None:
        mean, std = evaluate(self.model, self.eval_env, self.n_eval_episodes)
        errors = self.model.validation_errors() or {}
        if self.model.value_learner is not None:
            errors.update(self.model.value_errors() or {})
            if self.model.actor_model is not None and self.model.policy.uses_value:
                errors["actor_eval_mean"] = evaluate(self.model.actor_model, self.eval_env, self.n_eval_episodes)[0]
        row = {
            "seed": self.seed,
            "timesteps": self.num_timesteps,
            "episodes": self.model.replay_buffer.n_episodes_added,
            "eval_mean": round(mean, 2),
            "eval_std": round(std, 2),
            "wall_s": round(self.wall_offset + time.time() - self.started, 1),
            **{key: round(errors[key], 5) if key in errors else "" for key in FIELDS[6:]},
        }
        print(", ".join(f"{key}={value}" for key, value in row.items()), flush=True)
        self.model.save_replay_buffer(self.checkpoint.with_suffix(".pkl"))
        self.model.save(self.checkpoint.with_suffix(".zip"))
        new_file = not self.csv_path.exists()
        with open(self.csv_path, "a", newline="") as file:
            writer = csv.DictWriter(file, FIELDS)
            if new_file:
                writer.writeheader()
            writer.writerow(row)


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as file:
        return list(csv.DictReader(file))


def run_seed(args, hyperparams: dict, seed: int, run_dir: Path) -> list[dict]:
    run_dir.mkdir(parents=True, exist_ok=True)
    csv_path, checkpoint = run_dir / "curve.csv", run_dir / "checkpoint"
    rows = read_rows(csv_path)
    done = rows and int(rows[-1]["timesteps"]) >= args.total_timesteps
    if done:
        print(f"seed {seed}: finished earlier, reusing {csv_path}")
        return rows
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=seed)
    eval_env = make_vec_env(args.env, n_envs=args.eval_episodes, seed=10_000 + seed)
    callback = EvalCheckpointCallback(eval_env, args.eval_freq, args.eval_episodes, csv_path, checkpoint, seed)
    if rows and checkpoint.with_suffix(".zip").exists():
        model = PCPMPC.load(checkpoint.with_suffix(".zip"), env=env, device=args.device)
        model.load_replay_buffer(checkpoint.with_suffix(".pkl"))
        rows = [row for row in rows if int(row["timesteps"]) <= model.num_timesteps]
        callback.wall_offset = float(rows[-1]["wall_s"]) if rows else 0.0
        print(f"seed {seed}: resuming at {model.num_timesteps} env steps")
        remaining, reset = args.total_timesteps - model.num_timesteps, False
    else:
        if csv_path.exists():
            csv_path.unlink()
        model = PCPMPC("MlpPolicy", env, seed=seed, verbose=args.verbose, device=args.device, **hyperparams)
        remaining, reset = args.total_timesteps, True
    model.learn(remaining, callback=callback, reset_num_timesteps=reset, progress_bar=args.progress_bar)
    return read_rows(csv_path)


def plot(
    rows: list[dict],
    env_id: str,
    title: str,
    png: Path,
    random_return: float | None,
    baselines: dict[str, list[dict]] | None = None,
) -> None:
    """The curve (mean and min-max over seeds), earlier runs' curves (label -> rows) dashed, reference lines."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, baseline_rows in (baselines or {}).items():
        steps = sorted({int(row["timesteps"]) for row in baseline_rows})
        means = [np.mean([float(r["eval_mean"]) for r in baseline_rows if int(r["timesteps"]) == s]) for s in steps]
        ax.plot(steps, means, marker=".", linestyle="--", label=label)
    steps = sorted({int(row["timesteps"]) for row in rows})
    per_step = [[float(row["eval_mean"]) for row in rows if int(row["timesteps"]) == step] for step in steps]
    ax.plot(steps, [np.mean(v) for v in per_step], marker="o", label="PCPMPC (mean over seeds)")
    ax.fill_between(
        steps, [min(v) for v in per_step], [max(v) for v in per_step], alpha=0.25, label="min-max over seeds"
    )
    for (method, value), style in zip(
        reference_lines(env_id).items(), ["--", ":", "-.", (0, (1, 3)), (0, (5, 5)), "--"]
    ):
        ax.axhline(value, linestyle=style, color="gray", linewidth=1)
        ax.annotate(method, (steps[-1], value), fontsize=7, ha="right", va="bottom", color="gray")
    if random_return is not None:
        ax.axhline(random_return, color="red", linewidth=1, label=f"random policy ({random_return:.1f})")
    ax.set_xlabel("env steps")
    ax.set_ylabel("evaluation return (deterministic)")
    ax.set_title(textwrap.fill(title, 95), fontsize=8)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Swimmer-v5")
    parser.add_argument("--total-timesteps", type=int, default=200_000)
    parser.add_argument("--eval-freq", type=int, default=20_000, help="env steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument(
        "--conf", default=None, help="a zoo hyperparameter file: its --env entry are the settings, -p goes on top"
    )
    add_hyperparams_argument(parser)
    parser.add_argument("--tag", default="default", help="name of this configuration in the outputs")
    parser.add_argument("--work-dir", default="benchmarks/out", help="checkpoints and per-seed CSVs (not in git)")
    parser.add_argument("--output-dir", default="results", help="combined CSV and PNG")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--progress-bar", action="store_true")
    parser.add_argument("--verbose", type=int, default=0)
    parser.add_argument(
        "--baseline", nargs="*", default=[], metavar="CSV=LABEL", help="earlier curves (their CSV) drawn dashed"
    )
    args = parser.parse_args()
    for item in args.baseline:
        if "=" not in item or not Path(item.partition("=")[0]).is_file():
            parser.error(f"--baseline {item!r}: give CSV=LABEL with an existing CSV file")
    if args.threads:
        th.set_num_threads(args.threads)
    hyperparams = parse_hyperparams(args.hyperparams)
    if args.conf is not None:
        hyperparams = {**config_entry(args.conf, args.env), **hyperparams}

    name = f"learning_curve_{args.env}_{args.tag}"
    rows = []
    for seed in args.seeds:
        rows += run_seed(args, hyperparams, seed, Path(args.work_dir) / name / f"seed_{seed}")
    random_env = make_vec_env(args.env, n_envs=args.eval_episodes, seed=20_000)
    random_mean, random_std = evaluate(
        UniformRandomPolicy(random_env.action_space, seed=0), random_env, args.eval_episodes
    )

    os.makedirs(args.output_dir, exist_ok=True)
    csv_out, png_out = Path(args.output_dir) / f"{name}.csv", Path(args.output_dir) / f"{name}.png"
    with open(csv_out, "w", newline="") as file:
        writer = csv.DictWriter(file, FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    settings = ", ".join(f"{key}={value}" for key, value in hyperparams.items()) or "defaults"
    plot(
        rows,
        args.env,
        f"PCPMPC on {args.env} ({settings}; n_envs={args.n_envs}, seeds {args.seeds})",
        png_out,
        random_mean,
        {label: read_rows(Path(path)) for path, _, label in (item.partition("=") for item in args.baseline)},
    )
    final = [float(row["eval_mean"]) for row in rows if int(row["timesteps"]) == max(int(r["timesteps"]) for r in rows)]
    best = max(float(row["eval_mean"]) for row in rows)
    print(
        f"{args.env} [{settings}]: final eval return {np.mean(final):.1f} (seeds: {final}), best {best:.1f}, "
        f"random policy {random_mean:.1f} +/- {random_std:.1f}"
    )
    print(f"wrote {csv_out} and {png_out}")


if __name__ == "__main__":
    main()
