"""
Planning cost of ground-truth MPC (``PCPMPC(env, predictor="mujoco")``), measured side by side in one run.

1. Swimmer-v5 at H=100, N=50, K=5, 3 rounds: ms per action of the planner on the batched ``mujoco.rollout`` path,
   against the same CEM scoring each plan with a plain loop of ``env.unwrapped.set_state`` + ``env.step`` on a
   copy of the env (what the paper's MJC predictor does).
2. Every Gymnasium MuJoCo v5 env at ``--table-horizon``: ms per action of the path the env takes (fast rollout, or
   the exact ``env.step`` replay for envs whose reward needs more than the state), and of the replay path for all.

    python benchmarks/ground_truth_speed.py [--threads 2] [--out results/ground_truth_speed.csv]
"""

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from common import write_rows

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.simulator import MujocoSimulator
from sb3_mbrl.experiments.horizon_sweep import mujoco_v5_envs


def ms_per_action(model: PCPMPC, observation: np.ndarray, n_actions: int) -> float:
    """Median wall time of one planning call (the state carried over as in an episode), after one warm-up."""
    _, state = model.predict(observation)
    times = []
    for _ in range(n_actions):
        start = time.perf_counter()
        _, state = model.predict(observation, state)
        times.append(time.perf_counter() - start)
    return 1000.0 * float(np.median(times))


def plain_loop_score(env_id: str, model: PCPMPC):
    """Score plans as the paper's MJC: set_state(qpos, qvel) on a copy of the env, then env.step each action."""
    env = gym.make(env_id).unwrapped
    nq, nv = env.model.nq, env.model.nv
    simulator = model.policy.predictor.simulator

    def score(observations: th.Tensor, plans: th.Tensor, generator=None) -> th.Tensor:
        physics = observations[:, -simulator.state_size :].cpu().numpy()
        actions = model.policy.scale_action(plans).cpu().numpy()
        returns = np.zeros(plans.shape[:2])
        for env_index, plan_index in np.ndindex(*returns.shape):
            qpos = physics[env_index, 1 : 1 + nq]
            env.set_state(qpos, physics[env_index, 1 + nq : 1 + nq + nv])
            for action in actions[env_index, plan_index]:
                returns[env_index, plan_index] += env.step(action)[1]
        return th.as_tensor(returns)

    return score


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=None, help="rollout threads (default: all cores)")
    parser.add_argument("--n-actions", type=int, default=5, help="planning calls timed per configuration")
    parser.add_argument("--table-horizon", type=int, default=20)
    parser.add_argument("--out", default="results/ground_truth_speed.csv")
    args = parser.parse_args()
    kwargs = dict(predictor="mujoco", n_candidates=50, n_elites=5, cem_iterations=3, seed=0)
    kwargs["policy_kwargs"] = {"predictor_kwargs": {"n_threads": args.threads}}
    rows = []

    model = PCPMPC("Swimmer-v5", horizon=100, **kwargs)
    observation = model.get_env().reset()
    for _ in range(20):  # leave the reset pose
        observation, *_ = model.get_env().step(model.predict(observation)[0])
    fast = ms_per_action(model, observation, args.n_actions)
    model.policy.score = plain_loop_score("Swimmer-v5", model)
    plain = ms_per_action(model, observation, max(1, args.n_actions // 2))
    print(
        f"Swimmer-v5 H=100 N=50 3 rounds: rollout {fast:.0f} ms/action, plain set_state+step loop {plain:.0f} "
        f"ms/action, speed-up {plain / fast:.1f}x ({model.policy.predictor.simulator.n_threads} threads)"
    )
    rows.append(dict(env="Swimmer-v5", horizon=100, path="rollout", ms_per_action=fast))
    rows.append(dict(env="Swimmer-v5", horizon=100, path="plain set_state+step loop", ms_per_action=plain))

    for env_id in mujoco_v5_envs():
        model = PCPMPC(env_id, horizon=args.table_horizon, **kwargs)
        observation = model.get_env().reset()
        own_path = "rollout" if model.policy.predictor.simulator.fast else "env.step replay"
        timings = {own_path: ms_per_action(model, observation, args.n_actions)}
        if model.policy.predictor.simulator.fast:
            model.policy.predictor.simulator = MujocoSimulator(env_id, replay=True)
            timings["env.step replay"] = ms_per_action(model, observation, args.n_actions)
        print(
            f"{env_id:28s} H={args.table_horizon}: " + ", ".join(f"{p} {t:.0f} ms/action" for p, t in timings.items())
        )
        rows += [dict(env=env_id, horizon=args.table_horizon, path=p, ms_per_action=t) for p, t in timings.items()]

    write_rows(args.out, rows)


if __name__ == "__main__":
    main()
