"""
Return of ground-truth MPC against the planning horizon (paper 3.2, Fig. 4; Appendix A, Figs. 8 and 9).

    python -m sb3_mbrl.experiments.horizon_sweep --env Swimmer-v5 --horizons 10 50 100 150 200
    python -m sb3_mbrl.experiments.horizon_sweep --env HalfCheetah-v5 --horizons 10 20 30 40 50 100
    python -m sb3_mbrl.experiments.horizon_sweep --all-envs --horizons 5 20 50 --episode-steps 100

Each (env, horizon, seed) cell is one episode of ``PCPMPC(env, predictor="mujoco")`` scored with the env's original
reward. A finished cell is written to ``<out>/cells/`` as soon as it ends (atomically) and skipped on rerun, so an
interrupted sweep loses only the cell in progress; several processes may share one ``--out`` (each skips the cells
the others finished). After every cell the CSV and PNG are rewritten from all cells.
"""

import argparse
import json
import textwrap
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.files import save_figure_atomic, write_atomic
from sb3_mbrl.common.reference import PAPER_HORIZON_RETURNS, env_family
from sb3_mbrl.common.simulator import PhysicsStateObservation

CSV_FIELDS = [
    "env",
    "horizon",
    "seed",
    "episode_steps",
    "n_candidates",
    "n_elites",
    "cem_iterations",
    "candidate_std",
    "objective",
    "planning_action_noise",
    "warm_start",
    "return",
    "steps",
    "terminated",
    "max_abs_root_angle",
    "planning_ms_per_step",
    "wall_s",
]


def mujoco_v5_envs() -> list[str]:
    """Every Gymnasium MuJoCo v5 env id, sorted."""
    return sorted(
        env_id
        for env_id, spec in gym.registry.items()
        if env_id.endswith("-v5") and isinstance(spec.entry_point, str) and "gymnasium.envs.mujoco" in spec.entry_point
    )


def cell_name(config: dict[str, Any]) -> str:
    """File name of a cell: every setting that changes its result (the defaults of C and the warm start left out)."""
    std = "" if config["candidate_std"] == 0.2 else f"_std{config['candidate_std']:g}"
    cold = "" if config["warm_start"] else "_cold"
    return (
        f"{config['env']}_H{config['horizon']}_N{config['n_candidates']}_K{config['n_elites']}"
        f"_I{config['cem_iterations']}{std}_{config['objective']}_noise{config['planning_action_noise']:g}"
        f"_T{config['episode_steps']}{cold}_seed{config['seed']}.json"
    )


def run_cell(config: dict[str, Any], threads: int | None, step_bar: tqdm | None = None) -> dict[str, Any]:
    """
    One episode of ground-truth MPC; returns the config with its return, length, planning cost and the largest
    |qpos[2]| it reached (the root's pitch on HalfCheetah, Hopper, Walker2d: above pi/2 the body has flipped over).
    """
    env = PhysicsStateObservation(gym.make(config["env"], max_episode_steps=config["episode_steps"]))
    model = PCPMPC(
        env,
        predictor="mujoco",
        horizon=config["horizon"],
        n_candidates=config["n_candidates"],
        n_elites=config["n_elites"],
        cem_iterations=config["cem_iterations"],
        candidate_std=config["candidate_std"],
        objective=config["objective"],
        planning_action_noise=config["planning_action_noise"],
        policy_kwargs={"predictor_kwargs": {"n_threads": threads}},
        seed=config["seed"],
    )
    vec_env = model.get_env()
    vec_env.seed(config["seed"])
    observation = vec_env.reset()
    state, episode_start = None, np.ones(1, dtype=bool)
    episode_return, steps, planning_seconds, done, info = 0.0, 0, 0.0, False, {}
    root_angle_index = -model.policy.predictor.simulator.state_size + 3  # physics state: time, then qpos
    max_abs_root_angle = abs(float(observation[0, root_angle_index]))
    start = time.perf_counter()
    while not done:
        tic = time.perf_counter()
        action, state = model.predict(observation, state if config["warm_start"] else None, episode_start)
        planning_seconds += time.perf_counter() - tic
        observation, reward, dones, infos = vec_env.step(action)
        episode_return += float(reward[0])
        steps += 1
        done, info, episode_start = bool(dones[0]), infos[0], dones
        last_observation = info["terminal_observation"] if done else observation[0]
        max_abs_root_angle = max(max_abs_root_angle, abs(float(last_observation[root_angle_index])))
        if step_bar is not None:
            step_bar.update(1)
            step_bar.set_postfix(ret=f"{episode_return:.1f}", refresh=False)
    model.policy.predictor.simulator.close()
    vec_env.close()
    return {
        **config,
        "return": episode_return,
        "steps": steps,
        "terminated": not info.get("TimeLimit.truncated", False),
        "max_abs_root_angle": max_abs_root_angle,
        "planning_ms_per_step": 1000.0 * planning_seconds / steps,
        "wall_s": time.perf_counter() - start,
    }


# options added after cells were first written: an older cell ran with the default
CELL_DEFAULTS = {"candidate_std": 0.2, "warm_start": True}


def load_cells(cell_dir: Path) -> list[dict[str, Any]]:
    return [{**CELL_DEFAULTS, **json.loads(path.read_text())} for path in sorted(cell_dir.glob("*.json"))]


def write_csv(cells: list[dict[str, Any]], path: Path) -> None:
    rows = sorted(cells, key=lambda cell: (cell["env"], cell["horizon"], cell["seed"]))
    lines = [",".join(CSV_FIELDS)]
    lines += [",".join(str(row[field]) for field in CSV_FIELDS) for row in rows]
    write_atomic(path, "\n".join(lines) + "\n")


def summarize(cells: list[dict[str, Any]]) -> dict[str, dict[int, tuple[float, float, float]]]:
    """env -> horizon -> (mean, min, max) of the return over seeds."""
    table: dict[str, dict[int, list[float]]] = {}
    for cell in cells:
        table.setdefault(cell["env"], {}).setdefault(cell["horizon"], []).append(cell["return"])
    return {
        env: {h: (float(np.mean(r)), float(np.min(r)), float(np.max(r))) for h, r in sorted(by_h.items())}
        for env, by_h in sorted(table.items())
    }


def plot(cells: list[dict[str, Any]], path: Path, title: str) -> None:
    """Return against horizon per env (Fig. 4 / Fig. 8), the paper's values dashed (for 1000-step episodes); with
    several envs the histogram of best horizons (Fig. 9, ties to the shorter horizon) as the last panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = summarize(cells)
    n_panels = len(summary) + (len(summary) > 1)
    n_cols = min(n_panels, 4)
    n_rows = -(-n_panels // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(max(4.2 * n_cols, 6.5), 3.4 * n_rows + 0.4), squeeze=False)
    axes = axes.ravel()
    for ax, (env, by_horizon) in zip(axes, summary.items()):
        horizons = np.array(list(by_horizon))
        mean, low, high = (np.array(values) for values in zip(*by_horizon.values()))
        ax.plot(horizons, mean, "o-", label="sb3_mbrl, ground truth")
        ax.fill_between(horizons, low, high, alpha=0.25)
        paper = PAPER_HORIZON_RETURNS.get(env_family(env))
        full_episodes = all(cell["episode_steps"] == 1000 for cell in cells if cell["env"] == env)
        if paper and full_episodes:  # the paper's returns are over 1000 steps
            ax.plot(list(paper), list(paper.values()), "s--", color="gray", label="paper Fig. 4")
        ax.set(title=env, xlabel="planning horizon H", ylabel="episode return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if len(summary) > 1:
        ax = axes[len(summary)]
        best = [max(by_h, key=lambda h: by_h[h][0]) for by_h in summary.values()]
        all_horizons = sorted({h for by_h in summary.values() for h in by_h})
        ax.bar([str(h) for h in all_horizons], [best.count(h) for h in all_horizons])
        ax.set(title="best horizon (Fig. 9)", xlabel="planning horizon H", ylabel="envs")
        ax.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    fig.suptitle(textwrap.fill(title, 100 if n_cols > 1 else 80), fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    envs = parser.add_mutually_exclusive_group(required=True)
    envs.add_argument("--env", nargs="+", help="Gymnasium MuJoCo env ids")
    envs.add_argument("--all-envs", action="store_true", help="every Gymnasium MuJoCo v5 env (Fig. 8, 9)")
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 50, 100, 150, 200])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--episode-steps", type=int, default=1000, help="episode length (the envs' limit: 1000)")
    parser.add_argument("--n-candidates", type=int, default=50, help="N (paper 50)")
    parser.add_argument("--n-elites", type=int, default=5, help="K (paper 5)")
    parser.add_argument("--cem-iterations", type=int, default=3, help="CEM rounds (paper 3)")
    parser.add_argument("--candidate-std", type=float, default=0.2, help="step std of C (paper 0.2)")
    parser.add_argument("--objective", choices=["reward", "x_progress"], default="reward")
    parser.add_argument("--planning-action-noise", type=float, default=0.0, help="std of the handicap, [-1, 1] units")
    parser.add_argument("--no-warm-start", action="store_true", help="plan from scratch at every step")
    parser.add_argument("--threads", type=int, default=None, help="rollout threads (default: all cores)")
    parser.add_argument("--out", type=Path, default=Path("runs/horizon_sweep"), help="cells, CSV and PNG go here")
    parser.add_argument("--name", default=None, help="CSV/PNG file stem (default: from the envs)")
    args = parser.parse_args(argv)
    for name in ("horizons", "seeds"):
        if not getattr(args, name):
            parser.error(f"--{name} needs at least one value")
    if min(args.horizons) < 1 or args.episode_steps < 1:
        parser.error("--horizons and --episode-steps must be >= 1")
    known = set(gym.registry)
    for env_id in args.env or []:
        if env_id not in known:
            parser.error(f"--env: unknown env id {env_id!r}; MuJoCo v5 envs: {', '.join(mujoco_v5_envs())}")
    return args


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(argv)
    env_ids = mujoco_v5_envs() if args.all_envs else args.env
    cell_dir = args.out / "cells"
    cell_dir.mkdir(parents=True, exist_ok=True)
    stem = args.name or ("all_envs" if args.all_envs else "_".join(env_ids))
    configs = [
        {
            "env": env_id,
            "horizon": horizon,
            "seed": seed,
            "episode_steps": args.episode_steps,
            "n_candidates": args.n_candidates,
            "n_elites": args.n_elites,
            "cem_iterations": args.cem_iterations,
            "candidate_std": args.candidate_std,
            "objective": args.objective,
            "planning_action_noise": args.planning_action_noise,
            "warm_start": not args.no_warm_start,
        }
        for env_id in env_ids
        for horizon in args.horizons
        for seed in args.seeds
    ]
    todo = [config for config in configs if not (cell_dir / cell_name(config)).exists()]
    print(f"{len(configs)} cells, {len(configs) - len(todo)} already done, {len(todo)} to run -> {cell_dir}")
    names = {cell_name(config) for config in configs}
    with tqdm(total=len(todo), desc="cells", position=0, mininterval=5) as cell_bar:
        for config in todo:
            if (cell_dir / cell_name(config)).exists():  # finished meanwhile by another process on the same --out
                cell_bar.update(1)
                continue
            cell_bar.set_postfix(env=config["env"], H=config["horizon"], seed=config["seed"])
            with tqdm(total=config["episode_steps"], desc="steps", position=1, leave=False, mininterval=5) as step_bar:
                result = run_cell(config, args.threads, step_bar)
            write_atomic(cell_dir / cell_name(config), json.dumps(result, indent=1))
            cell_bar.update(1)
            tqdm.write(
                f"{config['env']} H={config['horizon']} seed={config['seed']}: return {result['return']:.1f} "
                f"in {result['steps']} steps, {result['planning_ms_per_step']:.0f} ms/step"
            )
            write_results(args, names, stem)
    cells = write_results(args, names, stem)
    for env, by_horizon in summarize(cells).items():
        row = ", ".join(f"H={h}: {mean:.1f}" for h, (mean, _, _) in by_horizon.items())
        print(f"{env}: {row}")
    return cells


def write_results(args: argparse.Namespace, names: set[str], stem: str) -> list[dict[str, Any]]:
    """Rewrite ``<stem>.csv`` and ``<stem>.png`` from the finished cells of this sweep; return those cells."""
    cells = [cell for cell in load_cells(args.out / "cells") if cell_name(cell) in names]
    write_csv(cells, args.out / f"{stem}.csv")
    plot(cells, args.out / f"{stem}.png", _title(args))
    return cells


def _title(args: argparse.Namespace) -> str:
    return (
        f"ground-truth CEM-MPC: N={args.n_candidates}, K={args.n_elites}, {args.cem_iterations} rounds, "
        f"C std {args.candidate_std:g}, "
        f"objective={args.objective}, action noise {args.planning_action_noise:g}, "
        f"{'' if not args.no_warm_start else 'no warm start, '}"
        f"{args.episode_steps}-step episodes, seeds {args.seeds}"
    )


if __name__ == "__main__":
    main()
