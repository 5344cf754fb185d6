"""
Planning cost of each planner at each budget (model evaluations per step), measured side by side in one run: the
ground-truth simulator (Swimmer-v5 H=100, HalfCheetah-v5 H=30) and the learned PCP (Swimmer's R=50, H=100 and
HalfCheetah's R=5, H=20, untrained 3x256 nets, 4 envs planned in one batch).

    python benchmarks/planner_cost.py [--budgets 150 600 1500] [--steps 3] [--out results/planner_study/planner_cost.csv]

Each (model, planner, budget) plans ``--steps`` consecutive timesteps with the warm start, after one warm-up step;
the configurations take turns round by round so that the machine's load falls on all of them alike. One rollout
thread and one torch thread. Prints and writes ms per action (one planning call for all envs).
"""

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from common import write_rows
from stable_baselines3.common.env_util import make_vec_env

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.simulator import PhysicsStateObservation
from sb3_mbrl.experiments.horizon_sweep import PLANNER_SETTINGS, candidates_for_budget

PLANNERS = ["cem", "icem", "random_shooting"]
# (label, env id, predictor, PCPMPC settings, n_envs)
MODELS = [
    ("Swimmer-v5 simulator H=100", "Swimmer-v5", "mujoco", {"horizon": 100}, 1),
    ("HalfCheetah-v5 simulator H=30", "HalfCheetah-v5", "mujoco", {"horizon": 30}, 1),
    ("Swimmer-v5 PCP R=50 H=100", "Swimmer-v5", "pcp", {"plan_range": 50, "horizon": 100}, 4),
    ("HalfCheetah-v5 PCP R=5 H=20", "HalfCheetah-v5", "pcp", {"plan_range": 5, "horizon": 20}, 4),
]


def build(env_id: str, predictor: str, settings: dict, n_envs: int, planner: str, budget: int) -> PCPMPC:
    base = {"planner": planner, "n_elites": 5, "cem_iterations": 3, "planner_settings": PLANNER_SETTINGS[planner]}
    kwargs = {"planner": planner, "n_candidates": candidates_for_budget(base, budget), **settings}
    policy_kwargs = {"planner_kwargs": dict(PLANNER_SETTINGS[planner])}
    if predictor == "mujoco":
        env = PhysicsStateObservation(gym.make(env_id))
        policy_kwargs["predictor_kwargs"] = {"n_threads": 1}
    else:
        env = make_vec_env(env_id, n_envs=n_envs, seed=0)
    return PCPMPC(env, predictor=predictor, policy_kwargs=policy_kwargs, seed=0, **kwargs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budgets", type=int, nargs="+", default=[150, 600, 1500])
    parser.add_argument("--steps", type=int, default=3, help="timed planning steps per configuration")
    parser.add_argument("--out", type=Path, default=Path("results/planner_study/planner_cost.csv"))
    args = parser.parse_args()
    th.set_num_threads(1)
    runs = []
    for label, env_id, predictor, settings, n_envs in MODELS:
        for planner in PLANNERS:
            for budget in args.budgets:
                model = build(env_id, predictor, settings, n_envs, planner, budget)
                observation = model.get_env().reset()
                _, state = model.predict(observation)  # warm-up
                runs.append(
                    {
                        "model": label,
                        "planner": planner,
                        "budget": budget,
                        "policy": model,
                        "observation": observation,
                        "state": state,
                        "seconds": [],
                    }
                )
    for _ in range(args.steps):  # round-robin: every configuration plans one step per round
        for run in runs:
            start = time.perf_counter()
            _, run["state"] = run["policy"].predict(run["observation"], run["state"])
            run["seconds"].append(time.perf_counter() - start)
    rows = []
    for run in runs:
        planner = run["policy"].planner
        rows.append(
            {
                "model": run["model"],
                "planner": run["planner"],
                "budget": run["budget"],
                "n_candidates": planner.n_candidates,
                "evaluations_per_step": planner.evaluations_per_step,
                "n_envs": run["policy"].n_envs,
                "ms_per_action": round(1000.0 * float(np.median(run["seconds"])), 2),
            }
        )
        print(", ".join(f"{key}={value}" for key, value in rows[-1].items()), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_rows(args.out, rows)


if __name__ == "__main__":
    main()
