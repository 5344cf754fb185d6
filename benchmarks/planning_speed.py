"""
Planning cost of the CEM planner with a PCP (R=50) and an ACP (R=1) at H=100, N=50, K=5, 3 rounds, for
n_envs 1 and 8, with the default net and the paper's 9x1000 SELU net, next to the machine's matmul rate
measured in the same run.

    python benchmarks/planning_speed.py [--device cpu] [--out results/planning_speed.csv]

Prints, per configuration: ms per action (one planning call for all envs), model-evaluated plan-steps per
second (n_envs * N * H * rounds / time), and the FLOP rate of the scoring alone as a fraction of the matmul rate.
"""

import argparse
import csv

import torch as th
from gymnasium import spaces
from torch import nn

from common import timed

from sb3_mbrl.pcpmpc.policies import PCPMPCPolicy

NETS = {"default 3x256": [256, 256, 256], "paper 9x1000": [1000] * 9}


def matmul_rate(device: str, size: int = 2048) -> float:
    """FLOP/s of a square fp32 GEMM."""
    a, b = th.randn(size, size, device=device), th.randn(size, size, device=device)
    seconds = timed(lambda: th.mm(a, b), repeats=10)
    return 2 * size**3 / seconds


def forward_flops(policy: PCPMPCPolicy, rows: int) -> float:
    linears = [m for m in policy.predictor.net if isinstance(m, nn.Linear)]
    return 2.0 * rows * sum(m.in_features * m.out_features for m in linears)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--obs-dim", type=int, default=8, help="Swimmer-v5: 8 observations, 2 actions")
    parser.add_argument("--act-dim", type=int, default=2)
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--out", default="results/planning_speed.csv")
    args = parser.parse_args()
    th.manual_seed(0)
    observation_space = spaces.Box(-10, 10, (args.obs_dim,))
    action_space = spaces.Box(-1, 1, (args.act_dim,))
    peak = matmul_rate(args.device)
    print(f"device {args.device}, torch threads {th.get_num_threads()}, fp32 matmul 2048^3: {peak / 1e9:.1f} GFLOP/s")
    rows = []
    with th.no_grad():
        for net_name, net_arch in NETS.items():
            for n_envs in (1, 8):
                timings = {}
                for plan_range in (50, 1):
                    policy = (
                        PCPMPCPolicy(
                            observation_space,
                            action_space,
                            lambda _: 1e-3,
                            predictor_kwargs=dict(plan_range=plan_range, horizon=args.horizon),
                            planner_kwargs=dict(horizon=args.horizon),
                            net_arch=net_arch,
                            activation_fn=nn.SELU,
                        )
                        .to(args.device)
                        .eval()
                    )
                    observations = th.randn(n_envs, args.obs_dim, device=args.device)
                    _, elites = policy.plan(observations)
                    repeats = 20 if plan_range > 1 else 3
                    plan_s = timed(lambda: policy.plan(observations, elites), repeats)
                    plans = policy.planner.sampler.sample(
                        n_envs, policy.planner.n_candidates, args.horizon, args.device
                    )
                    score_s = timed(lambda: policy.score(observations, plans), repeats)
                    n_calls = -(-args.horizon // plan_range)
                    flops = n_calls * forward_flops(policy, n_envs * policy.planner.n_candidates)
                    plan_steps = n_envs * policy.planner.n_candidates * args.horizon * policy.planner.n_iterations
                    row = {
                        "net": net_name,
                        "n_envs": n_envs,
                        "plan_range": plan_range,
                        "horizon": args.horizon,
                        "ms_per_action": round(1000 * plan_s, 3),
                        "plan_steps_per_s": round(plan_steps / plan_s),
                        "score_gflops": round(flops / score_s / 1e9, 1),
                        "fraction_of_matmul": round(flops / score_s / peak, 3),
                    }
                    timings[plan_range] = plan_s
                    rows.append(row)
                speed_up = timings[1] / timings[50]
                rows[-2]["speed_up_vs_acp"] = rows[-1]["speed_up_vs_acp"] = round(speed_up, 1)
                for row in rows[-2:]:
                    print(
                        f"{net_name:14s} n_envs={n_envs} R={row['plan_range']:2d} H={args.horizon}: "
                        f"{row['ms_per_action']:9.2f} ms/action, {row['plan_steps_per_s']:>11,} plan-steps/s, "
                        f"scoring {row['score_gflops']:6.1f} GFLOP/s ({100 * row['fraction_of_matmul']:.0f}% of matmul)"
                    )
                print(f"  PCP (R=50) is {speed_up:.1f}x faster than ACP (R=1) per action (target >= {0.8 * 50:.0f}x)")
    with open(args.out, "w", newline="") as file:
        writer = csv.DictWriter(file, list(rows[0]) + ["matmul_gflops"], extrasaction="ignore")
        writer.writeheader()
        writer.writerows({**row, "matmul_gflops": round(peak / 1e9, 1)} for row in rows)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
