"""
Return of ground-truth MPC against the planning horizon (paper 3.2, Fig. 4; Appendix A, Figs. 8 and 9).

    python -m sb3_mbrl.experiments.horizon_sweep --env Swimmer-v5 --horizons 10 50 100 150 200
    python -m sb3_mbrl.experiments.horizon_sweep --env HalfCheetah-v5 --horizons 10 20 30 40 50 100
    python -m sb3_mbrl.experiments.horizon_sweep --all-envs --horizons 5 20 50 --episode-steps 100
    python -m sb3_mbrl.experiments.horizon_sweep --env Swimmer-v5 --horizons 100 --planner icem --budgets 150 600

Each (env, horizon, budget, seed) cell is one episode of ``PCPMPC(env, predictor="mujoco", planner=...)`` scored with
the env's original reward. ``--budgets`` are model evaluations (plans scored) per timestep: each sets the planner's N
to the largest whose budget fits (CEM: N x rounds; iCEM: its shrinking populations, kept elites and mean plan). A
finished cell is written to ``<out>/cells/`` as soon as it ends (atomically) and skipped on rerun; a cell in progress
keeps its episode so far in ``<out>/partial/`` every 10 steps (the simulation's state, the planner's warm start, the
random states), so an interrupted sweep goes on from there, step for step the episode it would have been, and an
episode of many hours spans sittings. Several processes may share one ``--out`` (each skips the cells the others
finished). After every cell the CSV and PNG are rewritten from all cells.

``--jobs N`` runs N cells at a time as Ray tasks (``pip install -e ".[distributed]"``; ``--ray-address`` for a
cluster), each with ``--cpus-per-task`` CPUs and as many MuJoCo rollout threads (unless ``--threads``):

    python -m sb3_mbrl.experiments.horizon_sweep --all-envs --horizons 5 20 50 --jobs 8 --ray-address auto
"""

import argparse
import json
import pickle
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from sb3_mbrl import PCPMPC
from sb3_mbrl.common.distributed import TasksFailed, add_arguments, resources_from, run_tasks
from sb3_mbrl.common.files import pickle_atomic, save_figure_atomic, write_atomic
from sb3_mbrl.common.mpc_algorithm import PLANNER_ARGUMENTS
from sb3_mbrl.common.planners import PLANNERS, resolve_planner
from sb3_mbrl.common.reference import PAPER_HORIZON_RETURNS, PAPER_PLANNER_CEILINGS, env_family
from sb3_mbrl.common.simulator import PhysicsStateObservation, SimulationStability, mujoco_env

CSV_FIELDS = [
    "env",
    "planner",
    "horizon",
    "seed",
    "episode_steps",
    "evaluations_per_step",
    "n_candidates",
    "n_elites",
    "cem_iterations",
    "candidate_std",
    "objective",
    "planning_action_noise",
    "warm_start",
    "flip_penalty",
    "planner_settings",
    "return",
    "steps",
    "terminated",
    "max_abs_root_angle",
    "unstable_step",
    "stable_return",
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


# the settings of each planner that its cells record, with the sweep's command-line defaults
PLANNER_SETTINGS: dict[str, dict[str, Any]] = {
    "cem": {},
    "icem": {
        "noise_beta": 2.0,
        "population_decay": 1.25,
        "keep_elites_fraction": 0.3,
        "momentum": 0.1,
        "init_std": 0.5,
    },
    "random_shooting": {"candidate_distribution": "uniform"},
}
# planners that take K and rounds
ELITE_PLANNERS = ("cem", "icem")
# short tags of the planner settings in cell names
SETTING_TAGS = {
    "noise_beta": "b",
    "population_decay": "g",
    "keep_elites_fraction": "xi",
    "momentum": "a",
    "init_std": "s",
    "candidate_distribution": "",
}


def cell_name(config: dict[str, Any]) -> str:
    """File name of a cell: every setting that changes its result (the defaults of C and the warm start left out;
    a CEM cell keeps the name it had before other planners existed)."""
    std = "" if config["candidate_std"] == 0.2 else f"_std{config['candidate_std']:g}"
    cold = "" if config["warm_start"] else "_cold"
    flip = f"_flip{config['flip_penalty']:g}" if config["flip_penalty"] else ""
    planner = config["planner"]
    elites = f"_K{config['n_elites']}_I{config['cem_iterations']}" if planner in ELITE_PLANNERS else ""
    own = "".join(
        f"_{SETTING_TAGS[key]}{value:g}" if isinstance(value, float) else f"_{value}"
        for key, value in config["planner_settings"].items()
    )
    prefix = "" if planner == "cem" else f"{planner}{own}_"
    return (
        f"{config['env']}_H{config['horizon']}_{prefix}N{config['n_candidates']}{elites}"
        f"{std}_{config['objective']}_noise{config['planning_action_noise']:g}"
        f"_T{config['episode_steps']}{cold}{flip}_seed{config['seed']}.json"
    )


def planner_kwargs(config: dict[str, Any]) -> dict[str, Any]:
    """The PCPMPC arguments of a cell's planner."""
    kwargs = {"planner": config["planner"], "n_candidates": config["n_candidates"]}
    if config["planner"] in ELITE_PLANNERS:
        kwargs.update(n_elites=config["n_elites"], cem_iterations=config["cem_iterations"])
    return kwargs


def evaluations_per_step(config: dict[str, Any]) -> int:
    """Model evaluations per timestep of a cell's planner (its budget)."""
    kwargs = planner_kwargs(config)
    planner_class = resolve_planner(kwargs.pop("planner"))
    names = {name: planner_name for planner_name, name in PLANNER_ARGUMENTS.items()}
    kwargs = {names[key]: value for key, value in kwargs.items()}
    return planner_class(horizon=1, act_dim=1, **kwargs, **config["planner_settings"]).evaluations_per_step


def candidates_for_budget(config: dict[str, Any], budget: int) -> int:
    """The largest N whose planner scores at most ``budget`` plans per timestep (at least 2K, or 1)."""
    smallest = 2 * config["n_elites"] if config["planner"] in ELITE_PLANNERS else 1
    n_candidates = smallest
    least = evaluations_per_step({**config, "n_candidates": n_candidates})
    if least > budget:
        raise ValueError(
            f"--budgets {budget}: {config['planner']} with K={config['n_elites']} and {config['cem_iterations']} "
            f"rounds scores at least {least} plans per step (N = 2K = {smallest}); give a budget >= {least}"
        )
    while evaluations_per_step({**config, "n_candidates": n_candidates + 1}) <= budget:
        n_candidates += 1
    return n_candidates


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit:
    """The ``TimeLimit`` among ``env``'s wrappers."""
    while not isinstance(env, gym.wrappers.TimeLimit):
        env = env.env
    return env


def run_cell(
    config: dict[str, Any],
    threads: int | None,
    step_bar: tqdm | None = None,
    partial: Path | None = None,
    save_every: int = 10,
) -> dict[str, Any]:
    """
    One episode of ground-truth MPC; returns the config with its return, length, planning cost, the largest
    |qpos[2]| it reached (the root's pitch on HalfCheetah, Hopper, Walker2d: above pi/2 the body has flipped over),
    and ``unstable_step``: the first step at which the executed simulation went unstable (None: never), after which
    the return means nothing; ``stable_return`` is the return of the steps before it.

    With ``partial``, the episode so far is kept there every ``save_every`` steps (atomically): the simulation's
    ``MjData``, the planner's warm start, torch's and numpy's random states and the sums; a later call with the same
    ``partial`` goes on from it, to the same episode step for step.
    """
    env = gym.make(config["env"], max_episode_steps=config["episode_steps"])
    env = PhysicsStateObservation(SimulationStability(env))
    model = PCPMPC(
        env,
        predictor="mujoco",
        horizon=config["horizon"],
        candidate_std=config["candidate_std"],
        objective=config["objective"],
        planning_action_noise=config["planning_action_noise"],
        policy_kwargs={
            "predictor_kwargs": {"n_threads": threads, "flip_penalty": config["flip_penalty"]},
            "planner_kwargs": config["planner_settings"],
        },
        seed=config["seed"],
        **planner_kwargs(config),
    )
    vec_env = model.get_env()
    vec_env.seed(config["seed"])
    observation = vec_env.reset()
    root_angle_index = -model.policy.predictor.simulator.state_size + 3  # physics state: time, then qpos
    progress = {
        "observation": observation,
        "state": None,
        "episode_start": np.ones(1, dtype=bool),
        "episode_return": 0.0,
        "steps": 0,
        "planning_seconds": 0.0,
        "wall_s": 0.0,
        "done": False,
        "info": {},
        "unstable_step": None,
        "stable_return": None,
        "max_abs_root_angle": abs(float(observation[0, root_angle_index])),
    }
    simulation = mujoco_env(vec_env.envs[0])
    if partial is not None and partial.exists():
        progress = _restore(partial, simulation, _time_limit(vec_env.envs[0]))
        if step_bar is not None:
            step_bar.update(progress["steps"])
    start = time.perf_counter() - progress["wall_s"]
    while not progress["done"]:
        tic = time.perf_counter()
        state = progress["state"] if config["warm_start"] else None
        action, progress["state"] = model.predict(progress["observation"], state, progress["episode_start"])
        progress["planning_seconds"] += time.perf_counter() - tic
        progress["observation"], reward, dones, infos = vec_env.step(action)
        if progress["unstable_step"] is None and infos[0]["simulation_unstable"]:
            progress["unstable_step"], progress["stable_return"] = progress["steps"], progress["episode_return"]
        progress["episode_return"] += float(reward[0])
        progress["steps"] += 1
        progress["done"], progress["info"], progress["episode_start"] = bool(dones[0]), infos[0], dones
        done = progress["done"]
        last_observation = progress["info"]["terminal_observation"] if done else progress["observation"][0]
        progress["max_abs_root_angle"] = max(
            progress["max_abs_root_angle"], abs(float(last_observation[root_angle_index]))
        )
        if partial is not None and (done or progress["steps"] % save_every == 0):
            progress["wall_s"] = time.perf_counter() - start
            _keep(partial, progress, simulation)
        if step_bar is not None:
            step_bar.update(1)
            step_bar.set_postfix(ret=f"{progress['episode_return']:.1f}", refresh=False)
    model.policy.predictor.simulator.close()
    vec_env.close()
    steps, episode_return, unstable_step = progress["steps"], progress["episode_return"], progress["unstable_step"]
    return {
        **config,
        "return": episode_return,
        "steps": steps,
        "terminated": not progress["info"].get("TimeLimit.truncated", False),
        "max_abs_root_angle": progress["max_abs_root_angle"],
        "unstable_step": unstable_step,
        "stable_return": episode_return if unstable_step is None else progress["stable_return"],
        "planning_ms_per_step": 1000.0 * progress["planning_seconds"] / steps,
        "wall_s": time.perf_counter() - start,
    }


def _keep(partial: Path, progress: dict[str, Any], simulation) -> None:
    """Write the episode so far (``run_cell``'s ``partial``) atomically, with the whole ``MjData`` of the
    simulation (its state and what the env's next reward reads from it, such as body positions)."""
    import torch as th

    record = {**progress, "data": simulation.data, "torch_rng": th.get_rng_state(), "numpy_rng": np.random.get_state()}
    partial.parent.mkdir(parents=True, exist_ok=True)
    pickle_atomic(partial, record)


def _restore(partial: Path, simulation, time_limit: gym.wrappers.TimeLimit) -> dict[str, Any]:
    """The episode kept in ``partial``, with the simulation, the time limit's count and the random states set back."""
    import mujoco
    import torch as th

    with partial.open("rb") as file:
        record = pickle.load(file)
    mujoco.mj_copyData(simulation.data, simulation.model, record.pop("data"))
    th.set_rng_state(record.pop("torch_rng"))
    np.random.set_state(record.pop("numpy_rng"))
    time_limit._elapsed_steps = record["steps"]
    return record


# options added after cells were first written: an older cell ran with the default
CELL_DEFAULTS = {
    "candidate_std": 0.2,
    "warm_start": True,
    "planner": "cem",
    "planner_settings": {},
    "flip_penalty": 0.0,
    # cells written before the stability check: not checked ("unknown")
    "unstable_step": "unknown",
    "stable_return": None,
}


def load_cells(cell_dir: Path) -> list[dict[str, Any]]:
    cells = [{**CELL_DEFAULTS, **json.loads(path.read_text())} for path in sorted(cell_dir.glob("*.json"))]
    for cell in cells:
        cell.setdefault("evaluations_per_step", evaluations_per_step(cell))
    return cells


def write_csv(cells: list[dict[str, Any]], path: Path) -> None:
    rows = sorted(
        cells,
        key=lambda cell: (cell["env"], cell["planner"], cell["horizon"], cell["evaluations_per_step"], cell["seed"]),
    )

    def text(value: Any) -> str:
        if value is None:
            return ""
        if isinstance(value, dict):  # the planner's settings, in one CSV field
            return " ".join(f"{key}={item}" for key, item in value.items())
        return str(value)

    lines = [",".join(CSV_FIELDS)]
    lines += [",".join(text(row[field]) for field in CSV_FIELDS) for row in rows]
    write_atomic(path, "\n".join(lines) + "\n")


def unstable(cell: dict[str, Any]) -> bool:
    """Whether the cell's executed simulation went unstable (cells from before the check count as stable)."""
    return cell["unstable_step"] not in (None, "unknown")


def _planner_settings(cell: dict[str, Any]) -> dict[str, Any]:
    """A cell's ``planner_settings`` (empty for CEM and for cells from before they were recorded)."""
    settings = cell.get("planner_settings")
    return settings if isinstance(settings, dict) else {}


def varying_settings(cells: list[dict[str, Any]]) -> list[str]:
    """The planner settings (``planner_settings``' keys) whose values differ among ``cells``."""
    seen: dict[str, set] = {}
    for cell in cells:
        for key, value in _planner_settings(cell).items():
            seen.setdefault(key, set()).add(value)
    return sorted(key for key, values in seen.items() if len(values) > 1)


def series_label(cell: dict[str, Any], by: str, varying: Sequence[str] = ()) -> str:
    """What a line of the figure holds fixed: the planner and, ``by`` horizon, its budget; ``by`` budget, H; and the
    ``varying`` planner settings (``varying_settings``), so that cells of other settings are never averaged."""
    fixed = f"{cell['evaluations_per_step']} evals/step" if by == "horizon" else f"H={cell['horizon']}"
    settings = _planner_settings(cell)
    named = "".join(f", {key}={settings[key]}" for key in varying if key in settings)
    return f"{cell['planner']}, {fixed}{named}"


def summarize(
    cells: list[dict[str, Any]], by: str = "horizon"
) -> dict[str, dict[str, dict[int, tuple[float, float, float]]]]:
    """env -> line (planner and budget, or planner and H, and the planner settings that differ among the cells) ->
    horizon (or budget) -> (mean, min, max) over seeds; a cell whose executed simulation went unstable is left out (its
    return means nothing)."""
    x_field = "horizon" if by == "horizon" else "evaluations_per_step"
    varying = varying_settings(cells)
    table: dict[str, dict[str, dict[int, list[float]]]] = {}
    for cell in cells:
        if unstable(cell):
            continue
        line = table.setdefault(cell["env"], {}).setdefault(series_label(cell, by, varying), {})
        line.setdefault(cell[x_field], []).append(cell["return"])
    return {
        env: {
            label: {x: (float(np.mean(r)), float(np.min(r)), float(np.max(r))) for x, r in sorted(by_x.items())}
            for label, by_x in sorted(lines.items())
        }
        for env, lines in sorted(table.items())
    }


def plot(cells: list[dict[str, Any]], path: Path, title: str, by: str = "horizon") -> None:
    """Return against horizon per env (Fig. 4 / Fig. 8; ``by="budget"``: against model evaluations per step, log x),
    one line per planner and budget (or H), the range over seeds shaded; the paper's values dashed (for 1000-step
    episodes); by horizon and with several envs the histogram of best horizons (Fig. 9, ties to the shorter) last."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = summarize(cells, by)
    histogram = by == "horizon" and len(summary) > 1
    n_panels = len(summary) + histogram
    n_cols = min(n_panels, 4)
    n_rows = -(-n_panels // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(max(4.2 * n_cols, 6.5), 3.4 * n_rows + 0.4), squeeze=False)
    axes = axes.ravel()
    for ax, (env, lines) in zip(axes, summary.items()):
        for label, by_x in lines.items():
            xs = np.array(list(by_x))
            mean, low, high = (np.array(values) for values in zip(*by_x.values()))
            ax.plot(xs, mean, "o-", label=label if len(lines) > 1 else "sb3_mbrl, ground truth")
            ax.fill_between(xs, low, high, alpha=0.2)
        full_episodes = all(cell["episode_steps"] == 1000 for cell in cells if cell["env"] == env)
        paper = PAPER_HORIZON_RETURNS.get(env_family(env))
        if by == "horizon" and paper and full_episodes:  # the paper's returns are over 1000 steps
            ax.plot(list(paper), list(paper.values()), "s--", color="gray", label="paper Fig. 4 (CEM, 150 evals/step)")
        x_field = "horizon" if by == "horizon" else "evaluations_per_step"
        broken = [cell for cell in cells if cell["env"] == env and unstable(cell)]
        if broken:  # at the return of their steps before the simulation broke
            ax.plot(
                [cell[x_field] for cell in broken],
                [cell["stable_return"] for cell in broken],
                "x",
                color="red",
                label="simulation unstable (left out; return before it)",
            )
        for name, value in PAPER_PLANNER_CEILINGS.get(env_family(env), {}).items() if full_episodes else ():
            ax.axhline(value, color="gray", linestyle=":", label=name)
        ax.set(title=env, ylabel="episode return")
        if by == "horizon":
            ax.set_xlabel("planning horizon H")
        else:
            ax.set_xscale("log")
            ax.set_xlabel("model evaluations per step (plans scored)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    if histogram:
        ax = axes[len(summary)]
        best = [max(by_h, key=lambda h: by_h[h][0]) for lines in summary.values() for by_h in lines.values()]
        all_horizons = sorted({h for lines in summary.values() for by_h in lines.values() for h in by_h})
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
    parser.add_argument(
        "--planner", choices=sorted(PLANNERS), nargs="+", default=["cem"], help="the optimisers (paper: cem)"
    )
    parser.add_argument("--n-candidates", type=int, default=50, help="N (paper 50), unless --budgets sets it")
    parser.add_argument(
        "--budgets",
        type=int,
        nargs="+",
        default=None,
        help="model evaluations per step, one sweep each: N is the largest that fits (paper: 150 = 50 x 3 rounds)",
    )
    parser.add_argument("--n-elites", type=int, default=5, help="K (paper 5; cem and icem)")
    parser.add_argument("--cem-iterations", type=int, default=3, help="CEM rounds (paper 3; cem and icem)")
    icem = PLANNER_SETTINGS["icem"]
    parser.add_argument("--noise-beta", type=float, default=icem["noise_beta"], help="icem: colored-noise exponent")
    parser.add_argument("--population-decay", type=float, default=icem["population_decay"], help="icem: gamma")
    parser.add_argument("--keep-elites-fraction", type=float, default=icem["keep_elites_fraction"], help="icem: xi")
    parser.add_argument("--momentum", type=float, default=icem["momentum"], help="icem: alpha")
    parser.add_argument("--init-std", type=float, default=icem["init_std"], help="icem: first iteration's std")
    parser.add_argument(
        "--candidate-distribution",
        choices=["uniform", "correlated"],
        default=PLANNER_SETTINGS["random_shooting"]["candidate_distribution"],
        help="random_shooting: i.i.d. uniform actions (Nagabandi et al.) or the paper's C",
    )
    parser.add_argument("--candidate-std", type=float, default=0.2, help="step std of C (paper 0.2)")
    parser.add_argument("--objective", choices=["reward", "x_progress"], default="reward")
    parser.add_argument("--planning-action-noise", type=float, default=0.0, help="std of the handicap, [-1, 1] units")
    parser.add_argument("--no-warm-start", action="store_true", help="plan from scratch at every step")
    parser.add_argument(
        "--flip-penalty",
        type=float,
        default=0.0,
        help="planning only: subtracted per step with the root pitch beyond pi/2 (HalfCheetah, Hopper, Walker2d)",
    )
    parser.add_argument("--threads", type=int, default=None, help="rollout threads (default: all cores)")
    parser.add_argument("--out", type=Path, default=Path("runs/horizon_sweep"), help="cells, CSV and PNG go here")
    parser.add_argument("--name", default=None, help="CSV/PNG file stem (default: from the envs)")
    parser.add_argument("--report", action="store_true", help="run nothing: CSV and PNG from the finished cells")
    add_arguments(parser)
    args = parser.parse_args(argv)
    args.resources = resources_from(args, parser)
    for name in ("horizons", "seeds", "budgets"):
        if getattr(args, name) == []:
            parser.error(f"--{name} needs at least one value")
    if args.budgets and min(args.budgets) < 1:
        parser.error("--budgets must be >= 1")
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
    configs = []
    for planner in args.planner:
        base = {
            "planner": planner,
            "episode_steps": args.episode_steps,
            "n_candidates": args.n_candidates,
            "n_elites": args.n_elites if planner in ELITE_PLANNERS else None,
            "cem_iterations": args.cem_iterations if planner in ELITE_PLANNERS else None,
            "candidate_std": args.candidate_std,
            "objective": args.objective,
            "planning_action_noise": args.planning_action_noise,
            "warm_start": not args.no_warm_start,
            "flip_penalty": args.flip_penalty,
            "planner_settings": {key: getattr(args, key) for key in PLANNER_SETTINGS[planner]},
        }
        try:
            candidates = [candidates_for_budget(base, budget) for budget in args.budgets] if args.budgets else [None]
        except ValueError as error:
            raise SystemExit(f"horizon_sweep: error: {error}") from None
        for env_id in env_ids:
            for horizon in args.horizons:
                for n_candidates in candidates:
                    for seed in args.seeds:
                        config = {**base, "env": env_id, "horizon": horizon, "seed": seed}
                        config["n_candidates"] = n_candidates or args.n_candidates
                        config["evaluations_per_step"] = evaluations_per_step(config)
                        configs.append(config)
    todo = [config for config in configs if not (cell_dir / cell_name(config)).exists()]
    print(f"{len(configs)} cells, {len(configs) - len(todo)} already done, {len(todo)} to run -> {cell_dir}")
    if args.report:  # the finished cells only
        todo = []
    names = {cell_name(config) for config in configs}
    resources = args.resources
    # one job: the rollout threads of --threads (default all cores); on Ray: those of the task unless --threads
    threads = (args.threads or resources.cpus_per_task) if resources.uses_ray else args.threads
    shared = {"out": args.out.resolve(), "threads": threads, "step_bar": not resources.uses_ray}
    failed = None
    try:
        for config, result in run_tasks(sweep_cell, todo, resources, _describe, shared, desc="cells"):
            if not (cell_dir / cell_name(config)).exists():  # as soon as it ends, here whichever node ran it
                write_atomic(cell_dir / cell_name(config), json.dumps(result, indent=1))
            partial_path(args.out.resolve(), config).unlink(missing_ok=True)
            tqdm.write(
                f"{_describe(config)}: return {result['return']:.1f} in {result['steps']} steps, "
                f"{result['planning_ms_per_step']:.0f} ms/step"
            )
            write_results(args, names, stem)
    except TasksFailed as error:  # the finished cells are still drawn
        failed = error
    cells = write_results(args, names, stem)
    for env, lines in summarize(cells).items():
        for label, by_horizon in lines.items():
            row = ", ".join(f"H={h}: {mean:.1f}" for h, (mean, _, _) in by_horizon.items())
            print(f"{env} ({label}): {row}")
    if failed is not None:
        raise SystemExit(str(failed))
    return cells


def _describe(config: dict[str, Any]) -> str:
    return (
        f"{config['env']} {config['planner']} H={config['horizon']} N={config['n_candidates']} "
        f"({config['evaluations_per_step']} evals/step) seed={config['seed']}"
    )


def sweep_cell(config: dict[str, Any], out: Path, threads: int | None, step_bar: bool) -> dict[str, Any]:
    """
    The cell of ``config``: run (with a progress bar over its steps where ``step_bar``), unless another process on
    the same ``--out`` finished it meanwhile (then read back). ``main`` writes it to ``<out>/cells/``.
    """
    path = out / "cells" / cell_name(config)
    if path.exists():
        return {**CELL_DEFAULTS, **json.loads(path.read_text())}
    partial = partial_path(out, config)
    if step_bar:
        with tqdm(total=config["episode_steps"], desc="steps", position=1, leave=False, mininterval=5) as steps:
            return run_cell(config, threads, steps, partial=partial)
    return run_cell(config, threads, partial=partial)


def partial_path(out: Path, config: dict[str, Any]) -> Path:
    """Where the episode of ``config``'s cell is kept while it runs (``run_cell``'s ``partial``)."""
    return out / "partial" / f"{Path(cell_name(config)).stem}.pkl"


def write_results(args: argparse.Namespace, names: set[str], stem: str) -> list[dict[str, Any]]:
    """Rewrite ``<stem>.csv`` and ``<stem>.png`` from the finished cells of this sweep; return those cells."""
    cells = [cell for cell in load_cells(args.out / "cells") if cell_name(cell) in names]
    write_csv(cells, args.out / f"{stem}.csv")
    if not cells:  # nothing finished yet (a --report before any cell): no figure
        return cells
    plot(cells, args.out / f"{stem}.png", _title(args))
    if args.budgets and len(args.budgets) > 1:
        plot(cells, args.out / f"{stem}_budget.png", _title(args), by="budget")
    return cells


def _title(args: argparse.Namespace) -> str:
    if args.budgets:
        size = f"{'/'.join(map(str, args.budgets))} evals/step"
    else:
        size = f"N={args.n_candidates}"
    if set(args.planner) & set(ELITE_PLANNERS):
        size += f", K={args.n_elites}, {args.cem_iterations} rounds"
    own = ", ".join(f"{key} {getattr(args, key)}" for planner in args.planner for key in PLANNER_SETTINGS[planner])
    return (
        f"ground-truth MPC, {'/'.join(args.planner)}: {size}{', ' + own if own else ''}, C std {args.candidate_std:g}, "
        f"objective={args.objective}, action noise {args.planning_action_noise:g}, "
        f"{'' if not args.no_warm_start else 'no warm start, '}"
        f"{f'flip penalty {args.flip_penalty:g} (planning), ' if args.flip_penalty else ''}"
        f"{args.episode_steps}-step episodes, seeds {args.seeds}"
    )


if __name__ == "__main__":
    main()
