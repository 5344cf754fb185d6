"""
Do the defaults learn on whatever env a user brings? ``PCPMPC(env_id)`` with every default, trained for the default
budget or 20 episodes (whichever is larger), seed 0, then evaluated (deterministic) next to a random policy.

    python benchmarks/defaults.py                                  # all envs, one after another
    python benchmarks/defaults.py --envs Pendulum-v1 Hopper-v5     # a subset (run two such processes side by side)
    python benchmarks/defaults.py --report                         # CSV + PNG from the finished cells

Each env is one cell (``--out``/cells/ENV.json), written when it finishes; a rerun skips finished cells, and
processes sharing one ``--out`` skip the cells another one is running (``ENV.running`` holds its pid). The target:
the evaluation return above the random policy's mean plus three of its stds.
"""

import argparse
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.evaluation import UniformRandomPolicy, evaluate
from sb3_mbrl.common.files import save_figure_atomic, write_atomic

ENVS = [
    "Pendulum-v1",
    "InvertedPendulum-v5",
    "InvertedDoublePendulum-v5",
    "Reacher-v5",
    "Hopper-v5",
    "Swimmer-v5",
    "HalfCheetah-v5",
]


def run_cell(env_id: str, seed: int, eval_episodes: int, random_episodes: int) -> dict:
    episode_steps = gym.spec(env_id).max_episode_steps
    total_timesteps = max(PCPMPC.default_total_timesteps, 20 * episode_steps)
    model = PCPMPC(env_id, seed=seed)
    started = time.time()
    model.learn(total_timesteps, progress_bar=True)
    train_s = time.time() - started
    eval_env = make_vec_env(env_id, n_envs=eval_episodes, seed=seed + 1000)
    mean, std = evaluate(model, eval_env, eval_episodes)
    random_env = make_vec_env(env_id, n_envs=1, seed=seed + 2000)
    random_mean, random_std = evaluate(UniformRandomPolicy(random_env.action_space, seed), random_env, random_episodes)
    return {
        "env": env_id,
        "seed": seed,
        "plan_range": model.plan_range,
        "horizon": model.horizon,
        "total_timesteps": model.num_timesteps,
        "episodes": model.replay_buffer.n_episodes_added,
        "train_min": round(train_s / 60, 2),
        "eval_mean": mean,
        "eval_std": std,
        "random_mean": random_mean,
        "random_std": random_std,
        "threshold": random_mean + 3 * random_std,
        "above_target": bool(mean > random_mean + 3 * random_std),
    }


def report(out: Path) -> None:
    import matplotlib.pyplot as plt
    import pandas as pd

    cells = [json.loads(path.read_text()) for path in sorted((out / "cells").glob("*.json"))]
    order = {env: index for index, env in enumerate(ENVS)}
    table = pd.DataFrame(cells).sort_values("env", key=lambda column: column.map(order))
    write_atomic(out / "defaults.csv", table.to_csv(index=False))
    fig, ax = plt.subplots(figsize=(9, 4))
    x = np.arange(len(table))
    # returns in units of the random policy's spread: (return - random mean) / random std
    spread = table["random_std"].clip(lower=1e-9)
    margins = (table["eval_mean"] - table["random_mean"]) / spread
    bars = ax.bar(x, margins, color="C0", label="PCPMPC defaults")
    ax.bar_label(
        bars, [f"{m:.1f}\n(random {r:.1f})" for m, r in zip(table["eval_mean"], table["random_mean"])], fontsize=8
    )
    ax.axhline(3, color="k", ls="--", lw=1, label="target: random mean + 3 std")
    ax.set_xticks(x, table["env"], rotation=20, ha="right")
    ax.set_ylabel("(eval return - random mean) / random std")
    ax.set_ylim(top=margins.max() * 1.2)
    ax.set_title(f"PCPMPC(env_id) with the defaults, seed 0, {int(table['total_timesteps'].min()):,}+ env steps")
    ax.legend()
    fig.tight_layout()
    save_figure_atomic(fig, out / "defaults.png")
    print(table.to_string(index=False))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=ENVS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--random-episodes", type=int, default=50)
    parser.add_argument("--out", type=Path, default=Path("results/defaults"))
    parser.add_argument("--report", action="store_true", help="only write the CSV and PNG from finished cells")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    (args.out / "cells").mkdir(parents=True, exist_ok=True)
    if not args.report:
        for env_id in args.envs:
            cell = args.out / "cells" / f"{env_id}.json"
            running = cell.with_suffix(".running")
            if cell.exists() or (running.exists() and _alive(int(running.read_text()))):
                print(f"{env_id}: finished or running in another process, skipped")
                continue
            running.write_text(str(os.getpid()))
            result = run_cell(env_id, args.seed, args.eval_episodes, args.random_episodes)
            write_atomic(cell, json.dumps(result, indent=1))
            running.unlink()
            print(json.dumps(result))
    report(args.out)


if __name__ == "__main__":
    main()
