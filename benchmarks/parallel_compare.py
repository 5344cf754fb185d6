"""
Wall-clock of one ``compare`` with ``--jobs 1`` and with ``--jobs N`` (local Ray), side by side in one run, and
whether both give the same results (every ``evaluations.npz`` of the one equal to the other's, element for element).

    python benchmarks/parallel_compare.py --algos pcpmpc ppo --seeds 2 --n-timesteps 30000 --jobs 2

The two compares write to ``<work>/jobs1`` and ``<work>/jobsN`` (started afresh, so that both are timed from
scratch); the tables go to ``--out`` (``parallel_compare.csv``: the commands' wall-clock; ``_returns.csv``: per run,
its final return and wall-clock either way; ``.md``). ``--report`` runs nothing and rewrites the tables from
``<work>`` and the commands' wall-clock in ``parallel_compare.csv``.
"""

import argparse
import csv
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sb3_mbrl.common.files import write_atomic, write_csv_atomic
from sb3_mbrl.compare import run_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Swimmer-v5")
    parser.add_argument("--algos", nargs="+", default=["pcpmpc", "ppo"])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--n-timesteps", type=int, default=30_000)
    parser.add_argument("--eval-freq", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--work", type=Path, default=Path("logs/parallel_compare"))
    parser.add_argument("--out", type=Path, default=Path("results/parallel_compare"))
    parser.add_argument("--report", action="store_true", help="run nothing: the tables from the finished runs")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    walls = {}
    if args.report:
        with open(args.out / "parallel_compare.csv") as file:
            walls = {
                int(row["jobs"]): float(row["wall_min"]) * 60 for row in csv.DictReader(file) if row["jobs"].isdigit()
            }
    for jobs in () if args.report else (1, args.jobs):
        folder = args.work / f"jobs{jobs}"
        shutil.rmtree(folder, ignore_errors=True)
        command = [sys.executable, "-m", "sb3_mbrl.compare", "--env", args.env, "--algos", *args.algos]
        command += ["--seeds", str(args.seeds), "--n-timesteps", str(args.n_timesteps), "--jobs", str(jobs)]
        command += ["--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes)]
        command += ["-f", str(folder / "runs"), "--out", str(folder / "report")]
        print(" ".join(command[1:]), flush=True)
        folder.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        with (folder / "compare.log").open("w") as log:  # the zoo's output, away from the timings
            subprocess.run(command, check=True, stdout=log, stderr=subprocess.STDOUT)
        walls[jobs] = time.perf_counter() - start
        print(f"--jobs {jobs}: {walls[jobs] / 60:.2f} min", flush=True)
    rows = []
    for algo in args.algos:
        for seed in range(args.seeds):
            folders = [
                run_dir(args.work / f"jobs{jobs}" / "runs", algo, args.env, seed, algo) for jobs in (1, args.jobs)
            ]
            evaluations = [np.load(folder / "evaluations.npz") for folder in folders]
            run_walls = [json.loads((folder / "wall_clock.json").read_text())["wall_s"] for folder in folders]
            same = all(np.array_equal(evaluations[0][key], evaluations[1][key]) for key in evaluations[0].files)
            returns = [float(evaluation["results"][-1].mean()) for evaluation in evaluations]
            rows.append({"algo": algo, "seed": seed, "final_return_jobs1": returns[0], "identical": same})
            rows[-1][f"final_return_jobs{args.jobs}"] = returns[1]
            rows[-1].update(
                {"run_wall_s_jobs1": round(run_walls[0], 1), f"run_wall_s_jobs{args.jobs}": round(run_walls[1], 1)}
            )
    ratio = walls[1] / walls[args.jobs]
    summary = [{"jobs": jobs, "wall_min": round(wall / 60, 2)} for jobs, wall in walls.items()]
    write_csv_atomic(args.out / "parallel_compare.csv", summary + [{"jobs": "ratio", "wall_min": round(ratio, 2)}])
    write_csv_atomic(args.out / "parallel_compare_returns.csv", rows)
    lines = [
        f"# compare on {args.env}: {' '.join(args.algos)} x {args.seeds} seeds, {args.n_timesteps} env steps each",
        "",
        "| --jobs | wall-clock (min) |",
        "|---|---|",
        *(f"| {row['jobs']} | {row['wall_min']:.2f} |" for row in summary),
        "",
        f"speed-up: {ratio:.2f}x",
        "",
        f"| algo | seed | final eval return, --jobs 1 | --jobs {args.jobs} | evaluations.npz identical "
        f"| run wall-clock (s), --jobs 1 | --jobs {args.jobs} |",
        "|---|---|---|---|---|---|---|",
        *(
            f"| {row['algo']} | {row['seed']} | {row['final_return_jobs1']:.2f} | "
            f"{row[f'final_return_jobs{args.jobs}']:.2f} | {row['identical']} | {row['run_wall_s_jobs1']} | "
            f"{row[f'run_wall_s_jobs{args.jobs}']} |"
            for row in rows
        ),
    ]
    write_atomic(args.out / "parallel_compare.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
