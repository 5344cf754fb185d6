"""
Planning cost of the deterministic PCP, the probabilistic ensemble PCP and PETS, side by side in one run: each
model is built from a zoo hyperparameter entry (untrained networks; the cost does not depend on the weights),
plans ``--steps`` consecutive timesteps for 4 envs in one batch after one warm-up step, and the models take turns
step by step so that the machine's load falls on all alike. One torch thread. Prints and writes ms per planning
call (all envs) and network applications per plan (ceil(H / R) per particle).

    python benchmarks/ensemble_cost.py [--steps 5] [--out results/ensemble/ensemble_cost.csv]
"""

import argparse
import math
import time
from pathlib import Path

import torch as th
from common import model_from_config, write_rows
from stable_baselines3.common.env_util import make_vec_env

from sb3_mbrl import PCPMPC, PETS
from sb3_mbrl.zoo import hyperparams_dir

ENSEMBLE_CONF = Path(__file__).parent / "conf" / "pcpmpc_ensemble" / "pcpmpc.yml"
# (label, algorithm, hyperparameter file, env id, overrides)
MODELS = [
    ("PCPMPC PCP (pcpmpc.yml)", PCPMPC, hyperparams_dir() / "pcpmpc.yml", "HalfCheetah-v5", {}),
    ("PCPMPC ensemble E=5 P=5 (conf/pcpmpc_ensemble)", PCPMPC, ENSEMBLE_CONF, "HalfCheetah-v5", {}),
    ("PETS E=5 P=5 (pets.yml)", PETS, hyperparams_dir() / "pets.yml", "HalfCheetah-v5", {}),
    (
        "PETS E=5 P=20 (pets.yml, Chua's particles)",
        PETS,
        hyperparams_dir() / "pets.yml",
        "HalfCheetah-v5",
        {"n_particles": 20},
    ),
    ("PCPMPC PCP (pcpmpc.yml)", PCPMPC, hyperparams_dir() / "pcpmpc.yml", "Swimmer-v5", {}),
    (
        "PCPMPC ensemble E=5 P=5, Swimmer's R=50, H=100",
        PCPMPC,
        hyperparams_dir() / "pcpmpc.yml",
        "Swimmer-v5",
        {"predictor": "pe_pcp", "policy_kwargs": {"predictor_kwargs": {"ensemble_size": 5, "n_particles": 5}}},
    ),
    ("PETS E=5 P=5 (pets.yml)", PETS, hyperparams_dir() / "pets.yml", "Swimmer-v5", {}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("results/ensemble/ensemble_cost.csv"))
    args = parser.parse_args()
    th.set_num_threads(1)
    models = [
        (
            label,
            env_id,
            model_from_config(config, env_id, algorithm, make_vec_env(env_id, n_envs=4), seed=0, **overrides),
        )
        for label, algorithm, config, env_id, overrides in MODELS
    ]
    observations, states, seconds = {}, {}, {index: 0.0 for index in range(len(models))}
    for index, (_, env_id, model) in enumerate(models):
        observations[index] = th.as_tensor(model.env.reset(), dtype=th.float32)
        _, states[index] = model.policy.plan(observations[index])  # warm-up
    for _ in range(args.steps):
        for index, (_, _, model) in enumerate(models):
            start = time.perf_counter()
            _, states[index] = model.policy.plan(observations[index], states[index])
            seconds[index] += time.perf_counter() - start
    rows = []
    for index, (label, env_id, model) in enumerate(models):
        predictor, planner = model.predictor, model.planner
        particles = getattr(predictor, "n_particles", 1)
        rows.append(
            {
                "env": env_id,
                "model": label,
                "plan_range": predictor.plan_range,
                "horizon": planner.horizon,
                "ensemble_size": getattr(predictor, "ensemble_size", 1),
                "n_particles": particles,
                "plans_per_step": planner.evaluations_per_step,
                "applications_per_plan": particles * math.ceil(planner.horizon / predictor.plan_range),
                "ms_per_step": round(1000 * seconds[index] / args.steps, 1),
            }
        )
        print(rows[-1])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_rows(args.out, rows)


if __name__ == "__main__":
    main()
