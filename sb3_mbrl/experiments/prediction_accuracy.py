"""
Long-range prediction accuracy on a fixed dataset (paper 3.3, Fig. 5): ACP, RNN and PCPs trained on the same PPO
trajectories, their errors on held-out episodes against steps into the future, and their cost.

    python -m sb3_mbrl.experiments.prediction_accuracy --env Swimmer-v5

1. The dataset (``sb3_mbrl.experiments.ppo_dataset``): PPO trained by the zoo harness with checkpoints, each
   checkpoint's trajectories recorded; episodes split into training and validation ones.
2. Every model (``--models``: ``acp`` = f_1 trained on one-step windows, ``rnn`` = the same network trained by BPTT
   over up to ``--bptt-steps``, ``pcpR`` = f_R trained on windows of every R' in 1..R) gets the same network, the
   same optimiser (AMSGrad) and the same number of gradient steps of the same batch size on the training episodes.
3. On windows of the validation episodes: the absolute error of the predicted distance travelled (x_{t+k} - x_t;
   the prediction is read off the predicted return, see ``ppo_dataset``) and the state error (mean squared, in units
   of each dimension's std), for k = 1..``--max-steps``; and the cost of predicting ``--max-steps`` steps for
   ``--cost-plans`` plans with each model (ms, best of 3, one torch thread, side by side; network applications).

Each stage is kept under ``-f`` and reused on rerun (PPO run, ``dataset.pkl``, ``models/<name>.pt``); the CSVs and
the PNG go to ``--out``.
"""

import argparse
import re
import time
from pathlib import Path

import numpy as np
import torch as th
from torch import nn
from tqdm.auto import tqdm

from sb3_mbrl.common.files import save_figure_atomic, torch_save_atomic, write_csv_atomic
from sb3_mbrl.common.predictors import PlanConditionalPredictor
from sb3_mbrl.common.recurrent import RecurrentPredictor
from sb3_mbrl.experiments.ppo_dataset import (
    PPODataset,
    XProgress,
    load_or_build,
    predict_every_step,
    validation_windows,
)

MODEL_NAME = re.compile(r"^(acp|rnn|pcp(\d+))$")
LABELS = {"acp": "ACP (R=1)", "rnn": "RNN (BPTT)"}


def make_predictor(name: str, obs_dim: int, act_dim: int, args: argparse.Namespace) -> PlanConditionalPredictor:
    """A fresh model of ``--models``' ``name``, its initial weights drawn from ``--seed``."""
    match = MODEL_NAME.match(name)
    if match is None:
        raise ValueError(f"--models: {name!r} is not acp, rnn or pcpR (R an int, e.g. pcp50)")
    th.manual_seed(args.seed)
    network = dict(net_arch=args.net_arch, activation_fn=nn.SELU, horizon=args.max_steps)
    if name == "rnn":
        curriculum = int(args.curriculum_fraction * args.gradient_steps)
        return RecurrentPredictor(
            obs_dim, act_dim, bptt_steps=args.bptt_steps, curriculum_updates=curriculum, **network
        )
    plan_range = 1 if name == "acp" else int(match.group(2))
    return PlanConditionalPredictor(obs_dim, act_dim, plan_range=plan_range, intermediate_lengths="all", **network)


def label(name: str) -> str:
    return LABELS.get(name, f"PCP (R={name[3:]})")


@th.no_grad()
def held_out_loss(predictor: PlanConditionalPredictor, dataset: PPODataset, args: argparse.Namespace) -> float:
    """The model's own training loss on a fixed sample of the validation episodes (8 batches, the same windows at
    every call)."""
    rng = np.random.default_rng(args.seed + 2)
    batches = (predictor.sample_batch(dataset.buffer, args.batch_size, rng, validation=True) for _ in range(8))
    return float(np.mean([float(predictor.loss(batch)) for batch in batches]))


def train(
    predictor: PlanConditionalPredictor,
    dataset: PPODataset,
    args: argparse.Namespace,
    name: str,
    progress_path: Path | None = None,
    settings: dict | None = None,
) -> list[float]:
    """
    AMSGrad steps of ``--batch-size`` on the training episodes: ``--gradient-steps`` of them; with ``--patience P``,
    then on until the held-out loss (``held_out_loss``, every ``--eval-every`` steps) has not improved by 1% for P
    evaluations (at most ``--max-gradient-steps``), keeping the parameters of the best evaluation. Sets
    ``predictor.gradient_steps`` (those of the kept parameters), ``predictor.held_out_losses`` ((step, loss)) and
    ``predictor.train_seconds``.

    Every ``--eval-every`` steps the whole training state (parameters, optimiser, random generators, losses, the best
    evaluation) is written to ``progress_path`` with ``settings``; a later call with the same settings goes on from
    there and ends where an uninterrupted one would, to the last bit.

    :return: the training loss every 100 steps
    """
    rng = np.random.default_rng(args.seed)
    predictor.fit_normalizers(dataset.buffer, rng)
    optimizer = th.optim.Adam(predictor.parameters(), lr=args.learning_rate, amsgrad=True)
    losses, running, held_out = [], 0.0, []
    last_step = args.gradient_steps if args.patience is None else args.max_gradient_steps
    best, best_step, best_state, stale, first_step, seconds = np.inf, args.gradient_steps, None, 0, 1, 0.0
    if progress_path is not None and progress_path.exists():
        saved = th.load(progress_path, weights_only=False)
        if saved["settings"] == settings:
            predictor.load_state_dict(saved["state_dict"])
            optimizer.load_state_dict(saved["optimizer"])
            rng.bit_generator.state = saved["rng"]
            th.set_rng_state(saved["torch_rng"])
            losses, running, held_out = saved["losses"], saved["running"], saved["held_out"]
            best, best_step, best_state, stale = saved["best"], saved["best_step"], saved["best_state"], saved["stale"]
            first_step, seconds = saved["step"] + 1, saved["seconds"]
            print(f"training {name}: resuming at gradient step {saved['step']} ({progress_path})")
    start = time.perf_counter()
    for step in tqdm(range(first_step, last_step + 1), desc=f"training {name}", mininterval=5, initial=first_step - 1):
        batch = predictor.sample_batch(dataset.buffer, args.batch_size, rng)
        running += predictor.gradient_step(batch, optimizer)
        if step % 100 == 0:
            losses.append(float(running) / 100)
            running = 0.0
        if step % args.eval_every != 0:
            continue
        # the RNN's curriculum ends within --gradient-steps: its held-out sequences have their full length from there
        stop = False
        if args.patience is not None and step >= args.gradient_steps:
            held_out.append((step, held_out_loss(predictor, dataset, args)))
            if held_out[-1][1] < 0.99 * best:
                best, best_step, stale = held_out[-1][1], step, 0
                best_state = {key: value.clone() for key, value in predictor.state_dict().items()}
            else:
                stale += 1
                stop = stale >= args.patience
        if progress_path is not None and not stop and step < last_step:
            progress = dict(settings=settings, step=step, seconds=seconds + time.perf_counter() - start)
            progress.update(
                state_dict=predictor.state_dict(), optimizer=optimizer.state_dict(), rng=rng.bit_generator.state
            )
            progress.update(torch_rng=th.get_rng_state(), losses=losses, running=running, held_out=held_out)
            progress.update(best=best, best_step=best_step, best_state=best_state, stale=stale)
            torch_save_atomic(progress_path, progress)
        if stop:
            break
    if best_state is not None:
        predictor.load_state_dict(best_state)
    predictor.gradient_steps, predictor.held_out_losses = best_step, held_out
    predictor.train_seconds = seconds + time.perf_counter() - start
    return losses


def trained(name: str, dataset: PPODataset, args: argparse.Namespace) -> PlanConditionalPredictor:
    """
    The model ``name``, trained once and kept in ``-f/models/<name>.pt`` (with its settings and wall-clock); an
    interrupted training goes on from ``-f/models/<name>.progress.pt``.
    """
    obs_dim, act_dim = dataset.buffer.obs_dim, dataset.buffer.act_dim
    predictor = make_predictor(name, obs_dim, act_dim, args)
    path = args.log_folder / "models" / f"{name}.pt"
    settings = {
        key: getattr(args, key) for key in ("gradient_steps", "batch_size", "learning_rate", "net_arch", "seed")
    }
    settings.update(bptt_steps=args.bptt_steps, curriculum_fraction=args.curriculum_fraction)
    if args.patience is not None:
        settings.update(patience=args.patience, eval_every=args.eval_every, max_gradient_steps=args.max_gradient_steps)
    if path.exists():
        saved = th.load(path, weights_only=False)
        if saved["settings"] == settings:
            predictor.load_state_dict(saved["state_dict"])
            predictor.train_seconds, predictor.training_losses = saved["train_seconds"], saved["losses"]
            predictor.gradient_steps = saved.get("gradient_steps", args.gradient_steps)
            predictor.held_out_losses = saved.get("held_out_losses", [])
            return predictor.eval()
        print(f"{path} was trained with other settings ({saved['settings']}); training {name} again")
    progress_path = path.with_name(f"{name}.progress.pt")
    losses = predictor.training_losses = train(predictor, dataset, args, name, progress_path, settings)
    record = dict(state_dict=predictor.state_dict(), settings=settings, losses=losses)
    record.update(gradient_steps=predictor.gradient_steps, held_out_losses=predictor.held_out_losses)
    record["train_seconds"] = predictor.train_seconds
    torch_save_atomic(path, record)
    progress_path.unlink(missing_ok=True)
    return predictor.eval()


def errors_by_step(
    predictor: PlanConditionalPredictor, windows: tuple, x_progress: XProgress, state_std: th.Tensor
) -> tuple[np.ndarray, np.ndarray]:
    """Mean |predicted - true x progress| and state error (squared, units of std) at k = 1..K, ``(K,)`` each."""
    states, actions, xs = (th.as_tensor(array) for array in windows)
    predicted_states, predicted_returns = predict_every_step(predictor, states[:, 0], actions)
    n_steps = actions.shape[1]
    control = (actions**2).sum(dim=-1).cumsum(dim=1)  # sum of ||a||^2 over the first k actions, (batch, K)
    predicted_x = x_progress.from_control(predicted_returns, control)
    x_errors = (predicted_x - (xs[:, 1:] - xs[:, :1])).abs().mean(dim=0)
    state_errors = ((predicted_states - states[:, 1:]) / state_std).pow(2).mean(dim=(0, 2))
    assert x_errors.shape == (n_steps,)
    return x_errors.numpy(), state_errors.numpy()


@th.no_grad()
def prediction_costs(
    predictors: dict[str, PlanConditionalPredictor], obs_dim: int, args: argparse.Namespace, repeats: int = 3
) -> dict[str, dict]:
    """
    Per model: ms to predict ``--max-steps`` steps for ``--cost-plans`` plans (F_H's rollout, the best of
    ``repeats``, the models timed in turn in each repeat, so that they share the machine's load alike) and the
    network applications.
    """
    states = th.randn(args.cost_plans, obs_dim)
    plans = th.rand(args.cost_plans, args.max_steps, next(iter(predictors.values())).act_dim) * 2 - 1
    times: dict[str, list[float]] = {name: [] for name in predictors}
    for _ in range(repeats + 1):  # the first round warms up
        for name, predictor in predictors.items():
            start = time.perf_counter()
            predictor.rollout(states, plans)
            times[name].append(time.perf_counter() - start)
    return {
        name: {"ms": 1000 * min(times[name][1:]), "applications": -(-args.max_steps // predictor.plan_range)}
        for name, predictor in predictors.items()
    }


def plot(
    rows: list[dict],
    losses: list[dict],
    cost: dict[str, dict],
    path: Path,
    args: argparse.Namespace,
    dataset: PPODataset,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (x_axis, state_axis, cost_axis, loss_axis) = plt.subplots(1, 4, figsize=(20, 4.5))
    for index, name in enumerate(args.models):
        model_rows = [row for row in rows if row["model"] == name]
        steps = [row["step"] for row in model_rows]
        x_axis.plot(steps, [row["x_error"] for row in model_rows], color=f"C{index}", label=label(name))
        state_axis.plot(steps, [row["state_error"] for row in model_rows], color=f"C{index}", label=label(name))
        cost_axis.bar(index, cost[name]["ms"], color=f"C{index}")
        model_losses = [row for row in losses if row["model"] == name]
        loss_axis.plot(
            [row["step"] for row in model_losses],
            [row["loss"] for row in model_losses],
            color=f"C{index}",
            label=label(name),
        )
        cost_axis.text(
            index,
            cost[name]["ms"],
            f"{cost[name]['ms']:.0f} ms\n{cost[name]['applications']} appl.",
            ha="center",
            va="bottom",
            fontsize=7,
        )
    n_validation = int(np.sum(dataset.buffer.is_validation))
    x_axis.set(
        xlabel="timesteps into the future",
        ylabel="|error| of the distance travelled (x)",
        yscale="log",
        title="distance error",
    )
    state_axis.set(
        xlabel="timesteps into the future",
        ylabel="state error (squared, units of std)",
        yscale="log",
        title="state error",
    )
    cost_axis.set(
        xticks=range(len(args.models)),
        xticklabels=[label(name) for name in args.models],
        ylabel=f"ms to predict {args.max_steps} steps",
        yscale="log",
        title=f"cost: {args.cost_plans} plans, one CPU thread",
    )
    cost_axis.set_ylim(top=4 * max(cost[name]["ms"] for name in args.models))  # room for the bars' labels
    cost_axis.tick_params(axis="x", labelsize=7)
    loss_axis.set(
        xlabel="gradient step",
        ylabel="training loss (mean of 100 steps)",
        yscale="log",
        title=f"training (the RNN's at its curriculum length, 1 -> {args.bptt_steps})",
    )
    for axis in (x_axis, state_axis, loss_axis):
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    training = (
        f"{args.gradient_steps} gradient steps of {args.batch_size}"
        if args.patience is None
        else f"batches of {args.batch_size}, each model until its held-out loss stopped improving"
        f" (patience {args.patience} x {args.eval_every} steps)"
    )
    fig.suptitle(f"{args.env}: {n_validation} validation episodes of PPO checkpoints; the same network, {training}")
    fig.tight_layout()
    save_figure_atomic(fig, path)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Swimmer-v5")
    parser.add_argument("--models", nargs="+", default=["acp", "rnn", "pcp10", "pcp25", "pcp50"])
    parser.add_argument("--max-steps", type=int, default=200, help="steps into the future (paper: 200)")
    parser.add_argument("--bptt-steps", type=int, default=200, help="the RNN's longest sequence (paper: 200)")
    parser.add_argument(
        "--curriculum-fraction",
        type=float,
        default=0.75,
        help="the RNN's sequences grow from 1 to --bptt-steps over this fraction of the steps",
    )
    parser.add_argument(
        "--gradient-steps", type=int, default=4000, help="the same for every model (with --patience: the least)"
    )
    parser.add_argument(
        "--patience",
        type=int,
        default=None,
        help="train every model on until its held-out loss has not improved by 1%% for this many evaluations",
    )
    parser.add_argument("--eval-every", type=int, default=500, help="gradient steps between held-out evaluations")
    parser.add_argument("--max-gradient-steps", type=int, default=100_000, help="with --patience: at most")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--learning-rate", type=float, default=1e-3)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256, 256], help="SELU layers, every model")
    parser.add_argument("--ppo-timesteps", type=int, default=300_000)
    parser.add_argument("--checkpoint-freq", type=int, default=25_000, help="env steps between PPO checkpoints")
    parser.add_argument("--episodes-per-checkpoint", type=int, default=5)
    parser.add_argument("--validation-fraction", type=float, default=0.2, help="of the episodes")
    parser.add_argument("--eval-windows", type=int, default=1000, help="validation windows of --max-steps steps")
    parser.add_argument("--cost-plans", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-f", "--log-folder", type=Path, default=None, help="default: logs/prediction_accuracy/ENV")
    parser.add_argument("--out", type=Path, default=None, help="default: results/prediction_accuracy/ENV")
    args = parser.parse_args(argv)
    for name in (
        "max_steps",
        "bptt_steps",
        "gradient_steps",
        "batch_size",
        "ppo_timesteps",
        "checkpoint_freq",
        "episodes_per_checkpoint",
        "eval_windows",
        "cost_plans",
        "eval_every",
        "max_gradient_steps",
    ):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0.0 <= args.curriculum_fraction <= 1.0:
        parser.error(f"--curriculum-fraction must be in [0, 1], got {args.curriculum_fraction}")
    if args.patience is not None and args.patience < 1:
        parser.error(f"--patience must be >= 1, got {args.patience}")
    if args.max_gradient_steps < args.gradient_steps:
        parser.error(
            f"--max-gradient-steps ({args.max_gradient_steps}) must be >= --gradient-steps ({args.gradient_steps})"
        )
    for name in args.models:
        if MODEL_NAME.match(name) is None:
            parser.error(f"--models: {name!r} is not acp, rnn or pcpR (R an int, e.g. pcp50)")
    args.log_folder = args.log_folder or Path("logs/prediction_accuracy") / args.env
    args.out = args.out or Path("results/prediction_accuracy") / args.env
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    th.set_num_threads(1)
    args.log_folder.mkdir(parents=True, exist_ok=True)
    args.out.mkdir(parents=True, exist_ok=True)
    x_progress = XProgress(args.env)
    dataset = load_or_build(
        args.log_folder,
        args.env,
        args.ppo_timesteps,
        args.checkpoint_freq,
        args.episodes_per_checkpoint,
        args.validation_fraction,
        args.seed,
    )
    buffer = dataset.buffer
    print(
        f"dataset: {buffer.n_transitions} transitions, {len(buffer)} episodes ({int(np.sum(buffer.is_validation))} "
        f"validation) of {len(set(dataset.checkpoint_steps))} PPO checkpoints, returns "
        f"{min(dataset.episode_returns):.1f}..{max(dataset.episode_returns):.1f}"
    )
    windows = validation_windows(dataset, args.max_steps, args.eval_windows, np.random.default_rng(args.seed + 1))
    state_std = th.as_tensor(buffer.states().std(axis=0)).clamp(min=1e-6)
    rows, losses, errors, predictors = [], [], {}, {}
    for name in args.models:
        predictor = predictors[name] = trained(name, dataset, args)
        errors[name] = errors_by_step(predictor, windows, x_progress, state_std)
        for step, (x_error, state_error) in enumerate(zip(*errors[name]), start=1):
            rows.append({"model": name, "step": step, "x_error": float(x_error), "state_error": float(state_error)})
        losses += [
            {"model": name, "step": 100 * (index + 1), "loss": loss}
            for index, loss in enumerate(predictor.training_losses)
        ]
    cost = prediction_costs(predictors, buffer.obs_dim, args)
    summary = []
    for name, (x_errors, state_errors) in errors.items():
        summary.append(
            {
                "model": name,
                "label": label(name),
                **cost[name],
                "train_s": predictors[name].train_seconds,
                "gradient_steps": predictors[name].gradient_steps,
                **{f"x_error_{k}": float(x_errors[k - 1]) for k in (1, 10, 50, 100, 200) if k <= args.max_steps},
                **{f"state_error_{k}": float(state_errors[k - 1]) for k in (1, 50, 100, 200) if k <= args.max_steps},
            }
        )
        print(
            ", ".join(
                f"{key}={value:.4g}" if isinstance(value, float) else f"{key}={value}"
                for key, value in summary[-1].items()
            ),
            flush=True,
        )
    write_csv_atomic(args.out / "errors.csv", rows)
    write_csv_atomic(args.out / "summary.csv", summary)
    if losses:
        write_csv_atomic(args.out / "training_loss.csv", losses)
    held_out = [
        {"model": name, "step": step, "held_out_loss": loss}
        for name, predictor in predictors.items()
        for step, loss in predictor.held_out_losses
    ]
    if held_out:
        write_csv_atomic(args.out / "held_out_loss.csv", held_out)
    plot(rows, losses, cost, args.out / "prediction_accuracy.png", args, dataset)
    print(f"wrote {args.out}/errors.csv, summary.csv, training_loss.csv and prediction_accuracy.png")
    return {row["model"]: row for row in summary}


if __name__ == "__main__":
    main()
