"""
Fixed-seed behaviour check of a refactoring: train PCPMPC with explicit hyperparameters, record every action the
envs were given and the predictor's parameters, and compare two such records.

    git worktree add /tmp/before 169a209 && git -C /tmp/before apply "$PWD/benchmarks/behaviour_check_before.patch"
    PYTHONPATH=/tmp/before python benchmarks/behaviour_check.py run --out /tmp/before.npz   # the old code
    python benchmarks/behaviour_check.py run --out /tmp/after.npz                          # the new code
    python benchmarks/behaviour_check.py compare /tmp/before.npz /tmp/after.npz

169a209 is the last commit before the MPC redesign (e95a2d5: the ``MPCAlgorithm`` base, predictors and planners behind
interfaces); the patch switches only its random policy to the torch draws of the planner's sampler, which the redesign
made (same distribution C, another random stream).

The hyperparameters are spelled out (the package defaults before that redesign: R=50, H=100, 3x256 SELU, N=50, K=5,
3 rounds, M=4), so that a change of the defaults does not change what is checked. ``--package-defaults`` checks the
algorithm's defaults of the day instead (``--algo pets`` for PETS), with the same script run against both trees:

    PYTHONPATH=/tmp/before python benchmarks/behaviour_check.py run --package-defaults --algo pets --out /tmp/b.npz

Where the package has ``planning_dtype`` and ``fit_schedule``, the run plans in float32 (``--planning-dtype``) and
fits by the paper's epochs, the path every model took before those settings existed; ``--planning-dtype default``
with ``--package-defaults`` takes the package's defaults of both.
"""

import argparse
import inspect
import time

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnvWrapper

from sb3_mbrl import PCPMPC, PETS

SETTINGS = dict(
    plan_range=50,
    horizon=100,
    n_candidates=50,
    n_elites=5,
    cem_iterations=3,
    candidate_std=0.2,
    objective="reward",
    episodes_per_iteration=4,
    n_random_episodes=5,
    n_epochs=10,
    batch_size=256,
    learning_rate=1e-3,
    buffer_size=1_000_000,
    validation_fraction=0.1,
    predict_delta=True,
    policy_kwargs=dict(net_arch=[256, 256, 256]),
)


class RecordActions(VecEnvWrapper):
    """Keeps every action batch passed to ``step``, ``(n_steps, n_envs, act_dim)``."""

    def __init__(self, venv):
        super().__init__(venv)
        self.actions: list[np.ndarray] = []

    def step_async(self, actions: np.ndarray) -> None:
        self.actions.append(np.array(actions, copy=True))
        self.venv.step_async(actions)

    def step_wait(self):
        return self.venv.step_wait()

    def reset(self):
        return self.venv.reset()


def run(args: argparse.Namespace) -> None:
    th.set_num_threads(1)
    env = RecordActions(make_vec_env(args.env, n_envs=args.n_envs, seed=args.seed))
    algorithm = {"pcpmpc": PCPMPC, "pets": PETS}[args.algo]
    # the float32 planning path and the paper's epochs (the only ones before these settings existed), where the package
    # has the settings
    parameters = inspect.signature(algorithm).parameters
    legacy = {"planning_dtype": args.planning_dtype, "fit_schedule": "epochs"}
    pinned = {name: value for name, value in legacy.items() if name in parameters}
    if args.package_defaults:
        model = algorithm(env, seed=args.seed, **({} if args.planning_dtype == "default" else pinned))
    elif args.algo == "pcpmpc":
        model = PCPMPC(env, seed=args.seed, **SETTINGS, **pinned)
    else:
        raise SystemExit("--algo pets needs --package-defaults (the spelled-out settings are PCPMPC's)")
    started = time.time()
    model.learn(args.total_timesteps)
    # parameters and normalisers of the predictor, by name
    state = {f"predictor.{name}": value.cpu().numpy() for name, value in model.policy.predictor.state_dict().items()}
    np.savez(args.out, actions=np.stack(env.actions), **state)
    print(f"{model.num_timesteps} env steps in {time.time() - started:.0f} s; {len(env.actions)} action batches")


def compare(args: argparse.Namespace) -> None:
    before, after = np.load(args.before), np.load(args.after)
    identical = True
    for key in sorted(set(after.files) - set(before.files)):
        print(f"{key}: new, not in the old model {after[key].shape}")
    for key in before.files:
        if key not in after.files:
            print(f"{key}: missing in after")
            identical = False
            continue
        a, b = before[key], after[key]
        if a.shape != b.shape:
            print(f"{key}: shape {a.shape} vs {b.shape}")
            identical = False
        elif not np.array_equal(a, b):
            print(f"{key}: max abs difference {np.abs(a.astype(np.float64) - b).max():.3g}")
            identical = False
    verdict = "bit-identical" if identical else "DIFFERENT"
    print(f"{verdict}: actions {before['actions'].shape} and the old model's {len(before.files) - 1} state tensors")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    run_parser = commands.add_parser("run")
    run_parser.add_argument("--env", default="Swimmer-v5")
    run_parser.add_argument("--n-envs", type=int, default=4)
    run_parser.add_argument("--total-timesteps", type=int, default=20_000)
    run_parser.add_argument("--seed", type=int, default=0)
    run_parser.add_argument("--out", required=True)
    run_parser.add_argument("--algo", choices=["pcpmpc", "pets"], default="pcpmpc")
    run_parser.add_argument("--package-defaults", action="store_true", help="the algorithm's defaults, not SETTINGS")
    run_parser.add_argument(
        "--planning-dtype",
        default="float32",
        help="given where the package has it (with fit_schedule='epochs'); 'default': the package's defaults of both",
    )
    compare_parser = commands.add_parser("compare")
    compare_parser.add_argument("before")
    compare_parser.add_argument("after")
    args = parser.parse_args(argv)
    (run if args.command == "run" else compare)(args)


if __name__ == "__main__":
    main()
