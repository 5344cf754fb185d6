"""
The main job: train PCPMPC, then evaluate it next to a random policy. An env with an entry in
``hyperparams/pcpmpc.yml`` trains with that entry's settings (Swimmer-v5: the long plan R=50, H=100), any other env
with the package defaults.

    python -m sb3_mbrl.demo                      # Swimmer-v5, default budget, progress bar
    python -m sb3_mbrl.demo --env Hopper-v5 --total-timesteps 20000
"""

import argparse
import os
import time
from pathlib import Path
from typing import Any

import torch as th
import yaml
from stable_baselines3.common.env_util import make_vec_env

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.evaluation import UniformRandomPolicy, evaluate
from sb3_mbrl.zoo import ALGO_NAME, hyperparams_dir, model_kwargs


def zoo_settings(env_id: str) -> dict[str, Any]:
    """The model settings of ``env_id``'s entry in ``hyperparams/pcpmpc.yml`` (empty: the package defaults)."""
    with open(hyperparams_dir() / f"{ALGO_NAME}.yml") as file:
        entry = (yaml.safe_load(file) or {}).get(env_id, {})
    return model_kwargs(entry)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Swimmer-v5")
    parser.add_argument("--total-timesteps", type=int, default=PCPMPC.default_total_timesteps)
    parser.add_argument("--n-envs", type=int, default=4, help="envs planned for in one batch")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--save-path", default="runs/pcpmpc_{env}.zip", help="where the trained model goes")
    parser.add_argument("--tensorboard-log", default="runs/tb")
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=0,
        help="torch threads; 0: every core this process may use (a run alone: 2.1 min with 2 threads, 2.4 with 1)",
    )
    args = parser.parse_args(argv)
    th.set_num_threads(args.torch_threads or len(os.sched_getaffinity(0)))

    env = make_vec_env(args.env, n_envs=args.n_envs, seed=args.seed)
    settings = zoo_settings(args.env)
    print(f"{args.env}: {settings or 'the package defaults'}")
    model = PCPMPC(env, seed=args.seed, verbose=1, tensorboard_log=args.tensorboard_log, **settings)
    started = time.time()
    model.learn(args.total_timesteps, progress_bar=True)
    train_seconds = time.time() - started
    save_path = Path(args.save_path.format(env=args.env))
    save_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(save_path)

    eval_env = make_vec_env(args.env, n_envs=args.eval_episodes, seed=args.seed + 1000)
    mean, std = evaluate(model, eval_env, args.eval_episodes)
    random_mean, random_std = evaluate(
        UniformRandomPolicy(eval_env.action_space, args.seed), eval_env, args.eval_episodes
    )
    print(f"\n{args.env}: {model.num_timesteps} env steps in {train_seconds / 60:.1f} min, model saved to {save_path}")
    print(f"evaluation return over {args.eval_episodes} episodes (deterministic):")
    print(f"  PCPMPC        {mean:9.1f} +/- {std:.1f}")
    print(f"  random policy {random_mean:9.1f} +/- {random_std:.1f}")


if __name__ == "__main__":
    main()
