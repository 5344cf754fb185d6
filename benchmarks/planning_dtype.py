"""
Planning speed and fidelity by planning dtype and compilation, for the shipped configurations, in one run:

- ms per planning step (one ``policy.plan`` call for 4 envs, warm-started) and the network's achieved GFLOP/s for
  the float32 eager path (``planning_dtype="float32"``, what every model did before), float32 compiled, bfloat16
  eager and bfloat16 compiled; the same run's matmul peak (4096x1024 @ 1024x1024) in float32 and bfloat16;
- fidelity on a model trained ``--train-steps`` env steps: the scores of the same 150 candidate plans at each of
  10 states of its dataset under bfloat16 against float32: Spearman correlation, whether float32's best plan is in
  bfloat16's top 3, and the overlap of the top 5;
- the fit's cost: seconds per 1k env steps at |D| = 50k, 200k and 1M transitions (random data of the env's
  shapes) for the paper's ``fit_schedule="epochs"`` (10 passes over D per fit, one pass timed) and for
  ``"per_step"`` (0.5 gradient steps per new transition, a whole fit timed), fits every 4,000 env steps.

    python benchmarks/planning_dtype.py [--threads 1] [--out-dir results/planning_dtype]

Writes ``planning.csv``, ``fidelity.csv``, ``fit_cost.csv`` and ``planning_dtype.png`` under ``--out-dir``.
"""

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from common import model_from_config, timed, write_rows  # noqa: E402

from sb3_mbrl import PCPMPC, PETS  # noqa: E402
from sb3_mbrl.common.buffers import TrajectoryBuffer  # noqa: E402
from sb3_mbrl.common.files import save_figure_atomic  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
# name -> (hyperparameter file, env, algorithm)
CONFIGS = {
    "Swimmer PCP R=50 H=100 CEM": ("hyperparams/pcpmpc.yml", "Swimmer-v5", PCPMPC),
    "HalfCheetah PCP R=5 H=20 iCEM": ("hyperparams/pcpmpc.yml", "HalfCheetah-v5", PCPMPC),
    "HalfCheetah ensemble means": ("benchmarks/conf/pcpmpc_ensemble_mean/pcpmpc.yml", "HalfCheetah-v5", PCPMPC),
    "HalfCheetah PETS": ("hyperparams/pets.yml", "HalfCheetah-v5", PETS),
}
# variant -> (planning dtype, compiled)
VARIANTS = {
    "float32 eager": (th.float32, False),
    "float32 compiled": (th.float32, True),
    "bfloat16 eager": (th.bfloat16, False),
    "bfloat16 compiled": (th.bfloat16, True),
}


def median_ms(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` in ms, after a warm-up."""
    return 1000.0 * timed(fn, repeats, budget_s=15.0, statistic=np.median)


def matmul_peaks() -> dict[str, float]:
    """GFLOP/s of a 4096x1024 @ 1024x1024 product in float32 and in bfloat16."""
    peaks = {}
    for dtype in (th.float32, th.bfloat16):
        a, b = th.randn(4096, 1024, dtype=dtype), th.randn(1024, 1024, dtype=dtype)
        peaks[str(dtype).removeprefix("torch.")] = 2 * 4096 * 1024 * 1024 / median_ms(lambda: a @ b, 20) / 1e6
    return peaks


def network_flops(policy, observations, warm_start) -> int:
    """Matrix-product FLOPs of one planning step (counted on the float32 eager path)."""
    policy.predictor.configure_planning(th.float32, False)
    with FlopCounterMode(display=False) as counter:
        policy.plan(observations, warm_start)
    return counter.get_total_flops()


def train(name: str, args) -> tuple:
    config, env_id, algorithm = CONFIGS[name]
    env = make_vec_env(env_id, n_envs=4, seed=args.seed)
    model = model_from_config(ROOT / config, env_id, algorithm, env, seed=args.seed, planning_dtype="float32")
    started = time.time()
    model.learn(args.train_steps)
    print(f"{name}: trained {model.num_timesteps} env steps in {time.time() - started:.0f} s")
    return model, env


def planning_rows(name: str, model, env, peaks: dict[str, float]) -> list[dict]:
    policy = model.policy
    observations = th.as_tensor(env.reset(), dtype=th.float32)
    with th.no_grad():
        _, warm_start = policy.plan(observations)
        flops = network_flops(policy, observations, warm_start)
        rows, baseline = [], None
        for variant, (dtype, compiled) in VARIANTS.items():
            policy.predictor.configure_planning(dtype, compiled)
            started = time.perf_counter()
            policy.plan(observations, warm_start)  # the copy, and with compile the compilation
            first_s = time.perf_counter() - started
            ms = median_ms(lambda: policy.plan(observations, warm_start), repeats=40)
            baseline = baseline or ms
            peak = peaks["bfloat16" if dtype == th.bfloat16 else "float32"]
            rows.append(
                {
                    "config": name,
                    "variant": variant,
                    "ms_per_step": round(ms, 2),
                    "speed_up": round(baseline / ms, 2),
                    "network_gflops": round(flops / ms / 1e6, 1),
                    "fraction_of_peak": round(flops / ms / 1e6 / peak, 3),
                    "compile_s": round(policy.predictor.planning_compile_seconds if compiled else 0.0, 1),
                    "first_call_s": round(first_s, 2),
                    "network_mflop_per_step": round(flops / 1e6, 1),
                }
            )
            print(
                f"  {variant:18s} {ms:8.2f} ms/step  {baseline / ms:5.2f}x  {rows[-1]['network_gflops']:7.1f} GFLOP/s"
                f" ({100 * rows[-1]['fraction_of_peak']:.0f}% of its dtype's matmul peak)"
                + (f", compiled in {rows[-1]['compile_s']} s" if compiled else "")
            )
    return rows


def fidelity_rows(name: str, model, n_states: int = 10, n_plans: int = 150) -> list[dict]:
    """Scores of the same plans in bfloat16 against float32 at ``n_states`` states of the model's dataset."""
    policy, buffer = model.policy, model.replay_buffer
    states = buffer.episodes[-1][0]
    states = th.as_tensor(states[np.linspace(0, len(states) - 1, n_states).astype(int)])
    generator = th.Generator().manual_seed(0)
    plans = policy.planner.sampler.sample(n_states, n_plans, policy.planner.horizon, "cpu", generator)
    scores = {}
    with th.no_grad():
        for dtype in (th.float32, th.bfloat16):
            policy.predictor.configure_planning(dtype, False)
            scores[dtype] = policy.score(states, plans, th.Generator().manual_seed(1)).numpy()
    rows = []
    for index, (exact, low) in enumerate(zip(scores[th.float32], scores[th.bfloat16])):
        ranks_exact, ranks_low = np.argsort(np.argsort(exact)), np.argsort(np.argsort(low))
        rows.append(
            {
                "config": name,
                "state": index,
                "spearman": round(float(np.corrcoef(ranks_exact, ranks_low)[0, 1]), 5),
                "best_in_top3": bool(np.argmax(exact) in np.argsort(low)[-3:]),
                "top5_overlap": len(set(np.argsort(exact)[-5:]) & set(np.argsort(low)[-5:])) / 5,
            }
        )
    spearman = [row["spearman"] for row in rows]
    print(
        f"  fidelity: Spearman mean {np.mean(spearman):.5f} (min {min(spearman):.5f}), float32's best in bfloat16's"
        f" top 3 in {sum(row['best_in_top3'] for row in rows)}/{len(rows)}, top-5 overlap"
        f" {np.mean([row['top5_overlap'] for row in rows]):.2f}"
    )
    return rows


def random_dataset(obs_dim: int, act_dim: int, n_transitions: int, seed: int = 0) -> TrajectoryBuffer:
    """D of ``n_transitions`` transitions in 1000-step episodes of random numbers (shapes are what costs)."""
    rng = np.random.default_rng(seed)
    buffer = TrajectoryBuffer(obs_dim, act_dim, buffer_size=n_transitions)
    for _ in range(n_transitions // 1000):
        buffer.add_episode(rng.standard_normal((1001, obs_dim)), rng.uniform(-1, 1, (1000, act_dim)), rng.random(1000))
    return buffer


def fit_cost_rows(sizes: list[int], env_steps_per_fit: int = 4000) -> list[dict]:
    """Fit seconds per 1k env steps of HalfCheetah's PCP (``pcpmpc.yml``) on a D of each size, both schedules."""
    rows = []
    for size in sizes:
        buffer = None
        for schedule in ("epochs", "per_step"):
            model = model_from_config(
                ROOT / "hyperparams/pcpmpc.yml", "HalfCheetah-v5", fit_schedule=schedule, n_epochs=1, seed=0
            )
            buffer = buffer or random_dataset(model.policy.obs_dim, model.policy.act_dim, size)
            dataset_mb = sum(part.nbytes for episode in buffer.episodes for part in episode) / 2**20
            model.replay_buffer = buffer
            # as after the previous fit: the last env_steps_per_fit transitions are new
            model._transitions_at_last_fit = buffer.n_transitions_added - env_steps_per_fit
            model._setup_learn(1, None)
            started = time.perf_counter()
            model.fit_predictor()
            seconds = time.perf_counter() - started
            # the paper's fit is n_epochs=10 passes, of which one was timed
            fit_seconds = 10 * seconds if schedule == "epochs" else seconds
            rows.append(
                {
                    "transitions": size,
                    "fit_schedule": schedule,
                    "gradient_steps_per_fit": model._n_updates * (10 if schedule == "epochs" else 1),
                    "fit_s": round(fit_seconds, 2),
                    "fit_s_per_1k_env_steps": round(fit_seconds / (env_steps_per_fit / 1000), 3),
                    "dataset_mb": round(dataset_mb, 1),
                }
            )
            print(
                f"  |D| = {size:>9,} ({dataset_mb:.0f} MB) {schedule:8s}: {rows[-1]['gradient_steps_per_fit']:>6}"
                f" gradient steps per fit, {rows[-1]['fit_s_per_1k_env_steps']:.2f} s per 1k env steps"
            )
    return rows


def plot(planning: list[dict], fit_cost: list[dict], path: Path) -> None:
    figure, (left, right) = plt.subplots(1, 2, figsize=(13, 4.5))
    names = list(dict.fromkeys(row["config"] for row in planning))
    width = 0.8 / len(VARIANTS)
    for index, variant in enumerate(VARIANTS):
        speed = [next(r["speed_up"] for r in planning if r["config"] == n and r["variant"] == variant) for n in names]
        left.bar(np.arange(len(names)) + index * width, speed, width, label=variant)
    left.set_xticks(np.arange(len(names)) + 0.4 - width / 2, [name.replace(" ", "\n", 1) for name in names], fontsize=8)
    left.set_ylabel("planning speed-up over float32 eager")
    left.legend(fontsize=8)
    left.set_title("one planning step, 4 envs, one thread")
    for schedule in ("epochs", "per_step"):
        rows = [row for row in fit_cost if row["fit_schedule"] == schedule]
        right.plot([r["transitions"] for r in rows], [r["fit_s_per_1k_env_steps"] for r in rows], "o-", label=schedule)
    right.set_xscale("log")
    right.set_yscale("log")
    right.set_xlabel("|D| (transitions)")
    right.set_ylabel("fit seconds per 1k env steps")
    right.set_title("HalfCheetah PCP fit cost (fits every 4k env steps)")
    right.legend()
    figure.tight_layout()
    save_figure_atomic(figure, path)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--train-steps", type=int, default=12_000, help="env steps each model trains before")
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--fit-sizes", type=int, nargs="+", default=[50_000, 200_000, 1_000_000])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out-dir", default="results/planning_dtype")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    peaks = matmul_peaks()
    print(
        f"torch {th.__version__}, {th.get_num_threads()} thread(s); matmul 4096x1024 @ 1024x1024: "
        f"float32 {peaks['float32']:.0f} GFLOP/s, bfloat16 {peaks['bfloat16']:.0f} GFLOP/s"
    )
    planning, fidelity = [], []
    for name in args.configs:
        model, env = train(name, args)
        planning += planning_rows(name, model, env, peaks)
        fidelity += fidelity_rows(name, model)
        for row in planning[-len(VARIANTS) :]:
            row.update(matmul_float32_gflops=round(peaks["float32"]), matmul_bfloat16_gflops=round(peaks["bfloat16"]))
        write_rows(out / "planning.csv", planning)
        write_rows(out / "fidelity.csv", fidelity)
    print("fit cost:")
    fit_cost = fit_cost_rows(args.fit_sizes)
    write_rows(out / "fit_cost.csv", fit_cost)
    plot(planning, fit_cost, out / "planning_dtype.png")
    print(f"wrote {out}/planning.csv, fidelity.csv, fit_cost.csv, planning_dtype.png")


if __name__ == "__main__":
    main()
