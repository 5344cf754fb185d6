"""
How far apart the planner's candidates score, and how far their first actions are from the actor's: the scale that
``actor_regularization`` (lambda x the mean squared distance of a plan's first action from the actor's) is set
against. Loads a value-guided PCPMPC checkpoint (a model with ``terminal_value="sac"`` or ``"td3"``), plans
``--steps`` steps of real episodes with it, and reports per step the best candidate's lead over the median score
and the first actions' distances from the actor's action.

    python benchmarks/plan_scores.py --env HalfCheetah-v5 --steps 200 \
        --model benchmarks/out/lc/learning_curve_HalfCheetah-v5_value_td3_h10_arc10/seed_0/checkpoint.zip
"""

import argparse
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_mbrl import PCPMPC


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--dataset", type=Path, help="D beside the model (default: the model's path with .pkl)")
    parser.add_argument("--env", required=True)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    env = make_vec_env(args.env, n_envs=1, seed=args.seed)
    model = PCPMPC.load(args.model, env=env)
    model.load_replay_buffer(args.dataset or args.model.with_suffix(".pkl"))  # the value learner trains on D
    policy = model.policy
    if not (policy.uses_value and policy.value_function.has_actor):
        raise SystemExit(f"{args.model}: not a value-guided model with an actor (terminal_value 'sac' or 'td3')")
    last: dict[str, th.Tensor] = {}
    score = policy.score

    def recording_score(observations, plans, generator=None, actor_actions=None):
        scores = score(observations, plans, generator, actor_actions)
        last.update(plans=plans, scores=scores)  # the planner's last round is what it picks from
        return scores

    policy.score = recording_score
    leads, best_distances, median_distances = [], [], []
    observation, state = env.reset(), None
    for _ in range(args.steps):
        action, state = model.predict(observation, state)
        with th.no_grad():
            states = policy.predictor.planning_states(th.as_tensor(observation, dtype=th.float32))
            actor = policy.value_function.actions(states)  # (1, act_dim) in [-1, 1]
        scores, plans = last["scores"][0], last["plans"][0]  # (n_candidates,), (n_candidates, horizon, act_dim)
        distances = (plans[:, 0] - actor).square().mean(dim=-1)
        order = scores.argsort(descending=True)
        leads.append(float(scores[order[0]] - scores.median()))
        best_distances.append(float(distances[order[0]]))
        median_distances.append(float(distances.median()))
        observation, _, _, _ = env.step(action)
    print(f"{args.model} on {args.env}, {args.steps} planned steps:")
    print(f"  best candidate's score above the median: {np.mean(leads):.3f} (median over steps {np.median(leads):.3f})")
    print(f"  best candidate's first action, mean squared distance from the actor's: {np.mean(best_distances):.3f}")
    print(f"  median candidate's first action, the same distance: {np.mean(median_distances):.3f}")
    print(
        f"  lambda at which the penalty on the best candidate equals its lead: "
        f"{np.mean(leads) / max(np.mean(best_distances), 1e-9):.2f}"
    )


if __name__ == "__main__":
    main()
