"""
Delta-state vs raw-state targets (the paper predicts the raw state s_{t+R}), measured on one fixed dataset.

    python benchmarks/predictor_accuracy.py --dataset benchmarks/out/.../checkpoint.pkl --env Swimmer-v5
    python benchmarks/predictor_accuracy.py --env Swimmer-v5 --random-episodes 40   # random-policy data

Fits a fresh PCP of each kind on the same training episodes for the same number of fits (``n_epochs`` each) and
prints the held-out errors after every fit: the state error of f_R (in units of the state's std, comparable across
targets), and F_H's state and return errors over the planning horizon. Writes a CSV.
"""

import argparse
import csv

import torch as th
from stable_baselines3.common.logger import configure

from common import add_hyperparams_argument, parse_hyperparams

from sb3_mbrl import PCPMPC


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Swimmer-v5")
    parser.add_argument("--dataset", help="a TrajectoryBuffer saved by save_replay_buffer (default: random episodes)")
    parser.add_argument("--random-episodes", type=int, default=40)
    parser.add_argument("--fits", type=int, default=8, help="fits of n_epochs each")
    add_hyperparams_argument(parser)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/predictor_accuracy.csv")
    args = parser.parse_args()
    hyperparams = parse_hyperparams(args.hyperparams)

    dataset = None
    rows = []
    for predict_delta in (True, False):
        th.manual_seed(args.seed)
        model = PCPMPC(args.env, seed=args.seed, predict_delta=predict_delta, **hyperparams)
        model.set_logger(configure(None, []))
        if args.dataset:
            model.load_replay_buffer(args.dataset)
        elif dataset is None:
            model.n_random_episodes = args.random_episodes
            model.learn(args.random_episodes * model.get_env().envs[0].spec.max_episode_steps)
        if dataset is None:
            dataset = model.replay_buffer
        model.replay_buffer = dataset
        for fit in range(1, args.fits + 1):
            model.train()
            errors = model.validation_errors()
            rows.append({"predict_delta": predict_delta, "fit": fit, "epochs": fit * model.n_epochs, **errors})
            print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items()))
    with open(args.out, "w", newline="") as file:
        writer = csv.DictWriter(file, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"dataset: {dataset.n_transitions} transitions in {len(dataset)} episodes; wrote {args.out}")


if __name__ == "__main__":
    main()
