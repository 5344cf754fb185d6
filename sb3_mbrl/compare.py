"""
PCPMPC, PETS and PPO side by side: every (algo, seed) is trained by the same zoo harness (``sb3_mbrl.train``) with one
evaluation protocol (the zoo's EvalCallback: deterministic, the same ``--eval-freq`` in env steps and number of
episodes), then ``compare.png`` and ``compare.md`` are written from the zoo's own ``evaluations.npz`` and
``monitor.csv``.

    python -m sb3_mbrl.compare --env Swimmer-v5 --algos pcpmpc pets ppo --n-timesteps 200000 --seeds 3

An entry of ``--algos`` is a zoo algo (``pcpmpc``, ``pets``, ``ppo``...: its ``hyperparams/<algo>.yml``), a variant
shipped in ``hyperparams/`` (``pcpmpc-acp``, ``pcpmpc-rnn``, ``pcpmpc-paper``: the algo before the first ``-``, trained
with that file), or ``LABEL=ALGO:FILE.yml`` (ALGO trained with your file, drawn as LABEL): predictor variants side by
side with PPO (paper Fig. 7):

    python -m sb3_mbrl.compare --env Swimmer-v5 --algos pcpmpc pcpmpc-rnn pcpmpc-acp ppo --seeds 2

``--jobs N`` trains N (entry, seed) runs at a time as Ray tasks (``pip install -e ".[distributed]"``), on this
machine or, with ``--ray-address``, on a Ray cluster whose nodes all see ``-f`` at the same path (shared storage):

    python -m sb3_mbrl.compare --env Swimmer-v5 --algos pcpmpc ppo --seeds 3 --jobs 6
    python -m sb3_mbrl.compare --env Swimmer-v5 --algos pcpmpc ppo --seeds 3 --jobs 24 --ray-address auto

Every run's zoo process gets ``--num-threads`` = ``--cpus-per-task`` (default 1), so that results do not depend on
``--jobs``. A finished (algo, seed) run (its final model saved) is reused on rerun, when its budget is
``--n-timesteps``; an unfinished one (failed, killed, a session that ended) continues from its last checkpoint
(``sb3_mbrl.train --checkpoint-freq``: the model, its dataset or replay buffer and the evaluation record, kept at
every evaluation), so that a run longer than a sitting finishes over several. ``--report`` trains nothing and draws the
finished runs under ``-f`` as they are (seeds and budgets run as separate processes, an algo measured at a smaller
budget).

A value-guided MPC run (``pcpmpc_value``, ``terminal_value="sac"`` / ``"td3"``) also gets its learned actor alone
evaluated at the end on the same protocol (``model.actor_model``, no planning), in its own table of ``compare.md``.

Every finished run's small results (its evaluations as ``evaluations.csv``, the training episodes' ``monitor.csv``
files, ``wall_clock.json``) are kept in ``--out``/runs/<entry>_seed<k>/ as soon as it finishes, a few KB each, to commit
beside ``compare.md`` (``results/**/runs/`` is not git-ignored, but for PPO's, remade in minutes, and the monitor logs,
whose training-episode lines a fresh clone's ``--report`` leaves out of the wall-clock panel, and the long studies'
runs folders that ``.gitignore`` lists, which stay local): a later rerun without the ``-f`` folder, a fresh clone
included, reuses them (a study that takes several sittings trains only what is missing) and ``--report`` draws them.
"""

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stable_baselines3.common.monitor import load_results
from stable_baselines3.common.results_plotter import X_WALLTIME, ts2xy, window_func

from sb3_mbrl.common.checkpoints import read_checkpoint
from sb3_mbrl.common.distributed import TasksFailed, add_arguments, die_with_parent, resources_from, run_tasks
from sb3_mbrl.common.files import save_figure_atomic, write_atomic
from sb3_mbrl.common.reference import reference_lines
from sb3_mbrl.zoo import MPC_ALGOS


@dataclass(frozen=True)
class Entry:
    """One entry of ``--algos``: drawn as ``label``, trained as the zoo's ``--algo algo`` with ``config`` (None: the
    project's ``hyperparams/<algo>.yml``)."""

    label: str
    algo: str
    config: Path | None = None


def parse_entry(text: str) -> Entry:
    """``ALGO``, a shipped variant ``ALGO-VARIANT`` (``hyperparams/ALGO-VARIANT.yml``) or ``LABEL=ALGO:FILE.yml``."""
    from rl_zoo3.utils import ALGOS

    from sb3_mbrl.zoo import hyperparams_dir

    known = set(ALGOS) | set(MPC_ALGOS)
    label, equals, rest = text.partition("=")
    if equals:
        algo, colon, config = rest.partition(":")
        if not label or not colon or algo not in known or not Path(config).is_file():
            raise ValueError(
                f"--algos entry {text!r}: LABEL=ALGO:FILE.yml needs a label, an algo of {sorted(known)} and an "
                "existing hyperparameter file"
            )
        return Entry(label, algo, Path(config).resolve())  # absolute: Ray workers have their own cwd
    if text in known:
        return Entry(text, text)
    shipped = hyperparams_dir() / f"{text}.yml"
    algo = text.split("-")[0]
    if algo in known and shipped.is_file():
        return Entry(text, algo, shipped)
    variants = sorted(path.stem for path in hyperparams_dir().glob("*-*.yml"))
    raise ValueError(
        f"--algos entry {text!r} is neither an algo ({sorted(MPC_ALGOS)}, the zoo's) nor a variant in hyperparams/ "
        f"({variants}) nor LABEL=ALGO:FILE.yml"
    )


def seed_folder(root: Path, label: str, seed: int) -> Path:
    """The ``-f`` log folder of (entry, seed)."""
    return root / f"{label}_seed{seed}"


def run_dir(root: Path, label: str, env_id: str, seed: int, algo: str | None = None) -> Path:
    """Where the zoo writes the run of (entry, seed): its own folder, so that run ids never collide."""
    return seed_folder(root, label, seed) / (algo or label) / f"{env_id}_1"


def finished(folder: Path, env_id: str) -> bool:
    """Whether the run in ``folder`` ended (its final model and ``wall_clock.json`` are there)."""
    return (folder / f"{env_id}.zip").exists() and (folder / "wall_clock.json").exists()


def results_dir(out: Path, label: str, seed: int) -> Path:
    """Where the small results of (entry, seed) are kept, beside ``compare.md``."""
    return out / "runs" / f"{label}_seed{seed}"


def kept(folder: Path) -> bool:
    """Whether ``folder`` holds the kept results of a finished run (see ``keep_results``)."""
    return (folder / "evaluations.csv").exists() and (folder / "wall_clock.json").exists()


def keep_results(folder: Path, target: Path) -> None:
    """
    Copy the small results of the finished run in ``folder`` to ``target``: the zoo's evaluations as
    ``evaluations.csv`` (columns ``timesteps``, ``return_<i>``, ``length_<i>`` for the i-th eval episode), its
    ``*monitor.csv`` files and ``wall_clock.json``. Written to a temporary folder renamed into place, so that an
    interrupted copy leaves the last good one.
    """
    evaluations = np.load(folder / "evaluations.npz")
    results, lengths = evaluations["results"], evaluations["ep_lengths"]
    header = ["timesteps"] + [f"return_{i}" for i in range(results.shape[1])]
    header += [f"length_{i}" for i in range(lengths.shape[1])]
    lines = [",".join(header)]
    for step, returns, episode_lengths in zip(evaluations["timesteps"], results, lengths):
        lines.append(",".join([str(int(step)), *map(repr, map(float, returns)), *map(str, map(int, episode_lengths))]))
    temporary = target.with_name(f".{target.name}.tmp")
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    (temporary / "evaluations.csv").write_text("\n".join(lines) + "\n")
    for monitor in sorted(folder.glob("*monitor.csv")):
        shutil.copyfile(monitor, temporary / monitor.name)
    shutil.copyfile(folder / "wall_clock.json", temporary / "wall_clock.json")
    shutil.rmtree(target, ignore_errors=True)
    temporary.rename(target)


def finished_folder(args: argparse.Namespace, entry: Entry, seed: int) -> Path | None:
    """The finished run of (entry, seed): its zoo folder under ``-f``, else its kept results in ``--out``, else
    None."""
    folder = run_dir(args.log_folder, entry.label, args.env, seed, entry.algo)
    if finished(folder, args.env):
        return folder
    results = results_dir(args.out, entry.label, seed)
    return results if kept(results) else None


def reused(args: argparse.Namespace, entry: Entry, seed: int) -> Path | None:
    """The folder of a finished run of (entry, seed) at ``--n-timesteps`` (see ``finished_folder``), else None (a
    clear error for another budget)."""
    folder = finished_folder(args, entry, seed)
    if folder is None:
        return None
    budget = json.loads((folder / "wall_clock.json").read_text()).get("n_timesteps", args.n_timesteps)
    if budget != args.n_timesteps:
        raise ValueError(
            f"{folder} holds a finished run of {budget} env steps, not --n-timesteps {args.n_timesteps}: give "
            "another -f folder, or --report to draw the finished runs as they are"
        )
    print(f"{entry.label} seed {seed}: reusing {folder}")
    return folder


def train(job: tuple[Entry, int], args: argparse.Namespace) -> Path:
    """
    Train ``job`` = (entry, seed) through the zoo, keeping a checkpoint at every evaluation; an unfinished run (a
    stopped session, a killed job) continues from its last checkpoint, one without a checkpoint starts again. Returns
    the run folder, marked finished by its ``wall_clock.json`` once the zoo has exited without error. On Ray the
    zoo's output goes to ``train.log`` in the run's ``-f`` folder.
    """
    (entry, seed), resources = job, args.resources
    label, algo = entry.label, entry.algo
    folder = run_dir(args.log_folder, label, args.env, seed, algo)
    if finished(folder, args.env):  # finished since the runs to train were listed (another compare on -f)
        print(f"{label} seed {seed}: reusing {folder}, finished meanwhile")
        return folder
    log_folder = seed_folder(args.log_folder, label, seed)
    checkpoint = read_checkpoint(folder)
    if checkpoint is not None and checkpoint.get("eval_freq") != args.eval_freq:
        checkpoint = None  # another protocol: start again
    if checkpoint is None:
        shutil.rmtree(log_folder, ignore_errors=True)
    command = [sys.executable, "-m", "sb3_mbrl.train", "--algo", algo, "--env", args.env, "--seed", str(seed)]
    command += ["-n", str(args.n_timesteps), "-f", str(log_folder), "--checkpoint-freq", str(args.eval_freq)]
    if checkpoint is not None:
        command += ["--resume"]
        print(f"{label} seed {seed}: resuming from its checkpoint at {checkpoint['num_timesteps']} env steps")
    command += ["--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes)]
    command += ["--n-eval-envs", str(args.n_eval_envs), "--num-threads", str(resources.cpus_per_task)]
    if algo in MPC_ALGOS:  # the dataset D, for studies of the models on it; TensorBoard for where the time went
        command += ["--save-replay-buffer", "-tb", str(log_folder / "tb")]
    if args.conf_dir is not None and (args.conf_dir / f"{label}.yml").exists():
        command += ["-conf", str(args.conf_dir / f"{label}.yml")]
    elif entry.config is not None:
        command += ["-conf", str(entry.config)]
    if args.env_kwargs:
        command += ["--env-kwargs", *args.env_kwargs]
    print(f"{label} seed {seed}: {' '.join(command[1:])}", flush=True)
    start = time.perf_counter()
    log = log_folder / "train.log" if resources.uses_ray else None  # on Ray, away from the other tasks' output
    if log is not None:
        log_folder.mkdir(parents=True, exist_ok=True)
    with log.open("a") if log is not None else contextlib.nullcontext() as output:
        code = subprocess.run(
            command,
            check=False,
            stdout=output,
            stderr=subprocess.STDOUT if output else None,
            preexec_fn=die_with_parent,
        ).returncode
    if code != 0:
        where = f"its output in {log}:\n" + "\n".join(log.read_text().splitlines()[-15:]) if log else "its output above"
        raise RuntimeError(f"{label} seed {seed}: the zoo exited with {code}, {where}")
    # the wall-clock to train it: the sittings before, up to the checkpoint this one resumed from, and this one
    before = checkpoint["wall_s"] if checkpoint is not None else 0.0
    record = {"wall_s": before + time.perf_counter() - start, "n_timesteps": args.n_timesteps}
    record["costs"] = read_costs(log_folder / "tb")
    write_atomic(folder / "wall_clock.json", json.dumps(record))  # marks it finished
    return folder


# where an MPC run's wall-clock went (cumulative seconds) and D's memory, as its last TensorBoard values
COST_KEYS = ("time/planning_s", "time/fit_s", "time/value_s", "time/env_s", "train/dataset_mb")


def read_costs(tb_folder: Path) -> dict[str, float]:
    """
    Each of ``COST_KEYS`` in the TensorBoard events under ``tb_folder`` (empty when there are none: the baselines
    log no such values): the seconds are counted per sitting (events file) of a resumed run, so theirs is the sum of
    each sitting's last value (work redone after a resume included); D's memory is the last value.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    costs: dict[str, float] = {}
    for events in sorted(tb_folder.rglob("events.out.tfevents.*")):  # the sittings in order (a timestamp in the name)
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        for key in COST_KEYS:
            if key in accumulator.Tags()["scalars"]:
                value = float(accumulator.Scalars(key)[-1].value)
                costs[key] = costs.get(key, 0.0) + value if key.startswith("time/") else value
    return costs


def saved_test_env(folder: Path, env_id: str, n_envs: int, seed: int):
    """
    ``n_envs`` evaluation envs of the zoo run in ``folder`` (``<log folder>/<algo>/<env>_<k>``, finished or not), made
    as the zoo's ``enjoy`` makes them: the run's saved env settings and VecNormalize statistics, seeded from ``seed``;
    in this process (a ``DummyVecEnv``, as the envs of the zoo's EvalCallback), where ``create_test_env`` would start
    a process per env for more than one (3-4 s each on one core, for envs whose steps are a small part of a planning
    agent's evaluation).
    """
    import yaml
    from rl_zoo3.utils import create_test_env, get_saved_hyperparams
    from stable_baselines3.common.vec_env import DummyVecEnv

    stats_path = folder / env_id
    hyperparams, stats = get_saved_hyperparams(str(stats_path), test_mode=True)
    saved_args = yaml.load((stats_path / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    return create_test_env(
        env_id,
        n_envs=n_envs,
        stats_path=stats,
        seed=seed,
        should_render=False,
        hyperparams=hyperparams,
        env_kwargs=saved_args.get("env_kwargs") or {},
        vec_env_cls=DummyVecEnv,
    )


def saved_env_returns(model, folder: Path, env_id: str, n_envs: int, n_episodes: int, seed: int) -> list[float]:
    """Each of ``n_episodes`` deterministic episodes' return of ``model`` (any SB3 model) on ``saved_test_env``."""
    from stable_baselines3.common.evaluation import evaluate_policy

    env = saved_test_env(folder, env_id, n_envs, seed)
    try:
        returns, _ = evaluate_policy(
            model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True
        )
    finally:
        env.close()
    return [float(value) for value in returns]


def actor_return(folder: Path, env_id: str, seed: int, args: argparse.Namespace) -> float | None:
    """
    The return of a value-guided MPC run's learned actor alone (``model.actor_model``: its SAC / TD3 policy, no
    planning) on the compare protocol: ``--eval-episodes`` deterministic episodes on ``--n-eval-envs`` envs
    (``saved_test_env``). None for a run without an actor (any other algo).
    """
    algo = folder.parent.name
    if algo not in MPC_ALGOS:
        return None
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(args.resources.cpus_per_task)
    try:
        model = MPC_ALGOS[algo].load(folder / f"{env_id}.zip", device="cpu")
        if model.actor_model is None:
            return None
        returns = saved_env_returns(model.actor_model, folder, env_id, args.n_eval_envs, args.eval_episodes, seed)
        return float(np.mean(returns))
    finally:
        torch.set_num_threads(threads)


def add_actor_return(folder: Path, env_id: str, seed: int, args: argparse.Namespace) -> None:
    """Record ``actor_return`` (see there) in the finished zoo run's ``wall_clock.json``, once."""
    record = json.loads((folder / "wall_clock.json").read_text())
    if "actor_return" not in record:
        record["actor_return"] = actor_return(folder, env_id, seed, args)
        write_atomic(folder / "wall_clock.json", json.dumps(record))


@dataclass
class Run:
    """One finished (algo, seed) run, read back from the zoo's logs."""

    eval_steps: np.ndarray  # (n_evals,) env steps at each evaluation
    eval_returns: np.ndarray  # (n_evals,) mean deterministic eval return
    wall_s: float
    train_minutes: np.ndarray  # (n_episodes,) wall-clock at the end of each training episode (monitor.csv)
    train_returns: np.ndarray  # (n_episodes,)
    costs: dict[str, float]  # COST_KEYS' final values (MPC runs trained by compare; empty otherwise)
    actor_return: float | None = None  # a value-guided run's actor alone at the end (None: no actor)


def load_run(folder: Path) -> Run:
    """The zoo's ``evaluations.npz`` (or its kept ``evaluations.csv``) and ``*.monitor.csv`` (read with SB3's
    readers, as ``rl_zoo3.plots`` does; none: no training episodes, the run still in the tables and eval curves)."""
    if (folder / "evaluations.npz").exists():
        evaluations = np.load(folder / "evaluations.npz")
        eval_steps, eval_returns = evaluations["timesteps"], evaluations["results"].mean(axis=1)
    else:
        table = np.genfromtxt(folder / "evaluations.csv", delimiter=",", names=True, ndmin=1)
        return_columns = [name for name in table.dtype.names if name.startswith("return_")]
        eval_steps = table["timesteps"].astype(np.int64)
        eval_returns = np.stack([table[name] for name in return_columns], axis=1).mean(axis=1)
    if any(folder.glob("*monitor.csv")):
        monitor = load_results(str(folder))
        hours, _ = ts2xy(monitor, X_WALLTIME)
        train_returns = monitor["r"].to_numpy()
    else:  # a kept run from a fresh clone: its monitor.csv files are git-ignored, its evaluations are not
        hours, train_returns = np.zeros(0), np.zeros(0)
    record = json.loads((folder / "wall_clock.json").read_text())
    return Run(
        eval_steps=eval_steps,
        eval_returns=eval_returns,
        wall_s=record["wall_s"],
        costs=record.get("costs", {}),
        actor_return=record.get("actor_return"),
        train_minutes=np.asarray(hours) * 60,
        train_returns=train_returns,
    )


def summarize(runs: dict[str, list[Run]]) -> list[dict]:
    rows = []
    for algo, seeds in runs.items():
        final = [run.eval_returns[-1] for run in seeds]
        best = [run.eval_returns.max() for run in seeds]
        actors = [run.actor_return for run in seeds if run.actor_return is not None]
        rows.append(
            {
                "algo": algo,
                "seeds": len(seeds),
                "env_steps": int(min(run.eval_steps[-1] for run in seeds)),
                "final": (float(np.mean(final)), float(np.std(final))),
                "best": (float(np.mean(best)), float(np.std(best))),
                "wall_min": float(np.mean([run.wall_s for run in seeds])) / 60,
                "actor": (float(np.mean(actors)), float(np.std(actors)), len(actors)) if actors else None,
                # mean over the seeds that logged it
                "costs": {
                    key: float(np.mean([run.costs[key] for run in seeds if key in run.costs]))
                    for key in COST_KEYS
                    if any(key in run.costs for run in seeds)
                },
            }
        )
    return rows


def write_markdown(rows: list[dict], path: Path, args: argparse.Namespace) -> None:
    lines = [
        f"# {args.env}: {', '.join(entry.label for entry in args.entries)} side by side",
        "",
        (
            (
                "The finished runs under `-f` (`--report`), each algo trained by `python -m sb3_mbrl.train` for the env"
                " steps in its row"
                if args.report
                else f"Each algo trained by `python -m sb3_mbrl.train` for {args.n_timesteps} env steps"
            )
            + f", seeds {args.first_seed}..{args.first_seed + args.seeds - 1}; evaluation every {args.eval_freq} env"
            " steps,"
            f" {args.eval_episodes} deterministic episodes on {args.n_eval_envs} eval env(s) (the zoo's EvalCallback)."
            " Mean ± std over seeds."
        ),
        "",
        "| algo | seeds | env steps | final eval return | best eval return | wall-clock per seed (min) |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        final, best = row["final"], row["best"]
        lines.append(
            f"| {row['algo']} | {row['seeds']} | {row['env_steps']} | {final[0]:.1f} ± {final[1]:.1f} "
            f"| {best[0]:.1f} ± {best[1]:.1f} | {row['wall_min']:.1f} |"
        )
    acting = [row for row in rows if row["actor"] is not None]
    if acting:
        lines += [
            "",
            (
                "The learned actor alone (a value-guided run's SAC / TD3 policy, no planning), its final model on the"
                " same evaluation protocol:"
            ),
            "",
            "| algo | seeds | actor alone: final eval return |",
            "|---|---|---|",
        ]
        for row in acting:
            mean, std, count = row["actor"]
            lines.append(f"| {row['algo']} | {count} | {mean:.1f} ± {std:.1f} |")
    costed = [row for row in rows if row["costs"]]
    if costed:
        lines += [
            "",
            (
                "Where an MPC run's wall-clock went (minutes per seed, from its logged `time/*_s`; the rest is"
                " evaluation and the harness) and the memory of its dataset D at the end:"
            ),
            "",
            "| algo | planning | fit | value | env steps | D (MB) |",
            "|---|---|---|---|---|---|",
        ]
        for row in costed:
            costs = row["costs"]
            minutes = [
                f"{costs[key] / 60:.1f}" if key in costs else ""
                for key in ("time/planning_s", "time/fit_s", "time/value_s", "time/env_s")
            ]
            memory = f"{costs['train/dataset_mb']:.1f}" if "train/dataset_mb" in costs else ""
            lines.append(f"| {row['algo']} | {' | '.join(minutes)} | {memory} |")
    write_atomic(path, "\n".join(lines) + "\n")


def plot(runs: dict[str, list[Run]], path: Path, env_id: str, episode_window: int = 10) -> None:
    """Left: eval return against env steps (mean, min-max band over seeds, published numbers as lines).
    Right: training episode return (rolling mean over ``episode_window`` episodes) against wall-clock, per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_steps, by_time) = plt.subplots(1, 2, figsize=(12, 4.5))
    for index, (algo, seeds) in enumerate(runs.items()):
        n_evals = min(len(run.eval_steps) for run in seeds)
        steps = seeds[0].eval_steps[:n_evals]
        returns = np.stack([run.eval_returns[:n_evals] for run in seeds])
        label = f"{algo} (mean of {len(seeds)} seeds)" if len(seeds) > 1 else f"{algo} (1 seed)"
        by_steps.plot(
            steps, returns.mean(axis=0), "o-", color=f"C{index}", markersize=3, label=label
        )  # one eval: a dot
        by_steps.fill_between(steps, returns.min(axis=0), returns.max(axis=0), color=f"C{index}", alpha=0.2)
        for seed_index, run in enumerate(seeds):
            window = min(episode_window, len(run.train_returns))  # a short run still gets its line
            if window > 0:
                minutes, smoothed = window_func(run.train_minutes, run.train_returns, window, np.mean)
                label = algo if seed_index == 0 else None
                by_time.plot(minutes, smoothed, "o-", color=f"C{index}", markersize=2, linewidth=0.6, label=label)
    for index, (method, value) in enumerate(reference_lines(env_id).items()):
        by_steps.axhline(value, linestyle=":", color=f"C{index + len(runs)}", label=method, linewidth=1)
    by_steps.set(
        xlabel="env steps", ylabel="eval return (deterministic)", title=f"{env_id}: same harness, same protocol"
    )
    by_time.set(
        xlabel="wall-clock (min, log scale)",
        xscale="log",
        ylabel=f"training episode return (mean of {episode_window})",
        title="training episodes (monitor.csv), one line per seed",
    )
    for ax in (by_steps, by_time):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_figure_atomic(fig, path)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True)
    parser.add_argument("--algos", nargs="+", default=["pcpmpc", "ppo"])
    parser.add_argument("--n-timesteps", type=int, default=200_000)
    parser.add_argument("--seeds", type=int, default=3, help="how many seeds: first-seed .. first-seed + seeds - 1")
    parser.add_argument("--first-seed", type=int, default=0, help="e.g. --seeds 1 --first-seed 1 trains seed 1 only")
    parser.add_argument("--eval-freq", type=int, default=10_000, help="in env steps, the same for every algo")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument(
        "--n-eval-envs",
        type=int,
        default=None,
        help="the eval episodes are spread over these envs (default: one per episode; PCPMPC plans them in one batch)",
    )
    parser.add_argument("-f", "--log-folder", type=Path, default=Path("logs/compare"))
    parser.add_argument("--out", type=Path, default=Path("results/compare"), help="compare.png and compare.md go here")
    parser.add_argument(
        "--conf-dir", type=Path, default=None, help="<entry>.yml here replace the project's files (or a variant's)"
    )
    parser.add_argument("--env-kwargs", nargs="*", default=[], help="passed to the zoo, e.g. max_episode_steps:200")
    parser.add_argument(
        "--report",
        action="store_true",
        help="train nothing: draw and tabulate the finished runs under -f (whatever their budget), skip the others",
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    args.resources = resources_from(args, parser)
    # absolute: Ray workers do not share this process's working directory
    args.log_folder, args.out = args.log_folder.resolve(), args.out.resolve()
    if args.conf_dir is not None:
        args.conf_dir = args.conf_dir.resolve()
    if args.n_eval_envs is None:
        args.n_eval_envs = args.eval_episodes
    for name in ("n_timesteps", "seeds", "eval_freq", "eval_episodes", "n_eval_envs"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.first_seed < 0:
        parser.error(f"--first-seed must be >= 0, got {args.first_seed}")
    try:
        args.entries = [parse_entry(text) for text in args.algos]
    except ValueError as error:
        parser.error(str(error))
    labels = [entry.label for entry in args.entries]
    if len(set(labels)) < len(labels):
        parser.error(f"--algos: every entry needs its own label, got {labels}")
    return args


def keep(folder: Path | None, label: str, seed: int, args: argparse.Namespace) -> None:
    """Keep the small results of the finished zoo run in ``folder`` in ``--out`` (already kept ones: nothing)."""
    if folder is not None and not kept(folder):
        add_actor_return(folder, args.env, seed, args)
        keep_results(folder, results_dir(args.out, label, seed))


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    failed = None
    if args.report:
        folders = {(entry.label, seed): finished_folder(args, entry, seed) for entry in args.entries for seed in seeds}
        if not any(folders.values()):
            raise SystemExit(f"--report: no finished run of {args.algos} under {args.log_folder} or {args.out}/runs")
    else:
        folders = {(entry.label, seed): reused(args, entry, seed) for entry in args.entries for seed in seeds}
        todo = [(entry, seed) for entry in args.entries for seed in seeds if folders[(entry.label, seed)] is None]
        try:
            for (entry, seed), folder in run_tasks(
                train, todo, args.resources, describe=lambda job: f"{job[0].label} seed {job[1]}", shared={"args": args}
            ):
                folders[(entry.label, seed)] = folder
                keep(folder, entry.label, seed, args)  # now: a compare stopped later loses none of its finished runs
        except TasksFailed as error:  # the finished runs are still drawn
            failed = error
        if failed is not None and not any(folders.values()):
            raise SystemExit(str(failed))
    for (label, seed), folder in folders.items():  # runs reused from -f, finished by an earlier compare
        keep(folder, label, seed, args)
    runs = {
        entry.label: [load_run(folders[(entry.label, seed)]) for seed in seeds if folders[(entry.label, seed)]]
        for entry in args.entries
    }
    runs = {label: label_runs for label, label_runs in runs.items() if label_runs}
    args.out.mkdir(parents=True, exist_ok=True)
    rows = summarize(runs)
    write_markdown(rows, args.out / "compare.md", args)
    plot(runs, args.out / "compare.png", args.env)
    print((args.out / "compare.md").read_text())
    if failed is not None:
        raise SystemExit(f"{failed}\nthe runs that finished are drawn in {args.out}")
    return rows


if __name__ == "__main__":
    main()
