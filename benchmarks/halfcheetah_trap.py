"""
Why ground-truth CEM-MPC does badly on HalfCheetah-v5 with the paper's planner, and what closes the gap.

Runs one ground-truth MPC episode per variant (seed 0) through the horizon sweep's cells (resumable: finished
variants are skipped), then writes a CSV and a bar chart of return and of the largest root pitch |qpos[2]| the
cheetah reached (above pi/2 it has turned over; about 2 pi per somersault).

    python benchmarks/halfcheetah_trap.py [--episode-steps 200] [--threads 1] [--out results/halfcheetah_trap]
"""

import argparse
import csv
from pathlib import Path

from sb3_mbrl.common.files import save_figure_atomic
from sb3_mbrl.experiments import horizon_sweep

# label -> horizon sweep options; all at the paper's N=50, K=5, 3 rounds, C std 0.2 unless they say otherwise
VARIANTS = {
    "paper planner, H=40": ["--horizons", "40"],
    "x-progress objective": ["--horizons", "40", "--objective", "x_progress"],
    "action noise 0.3": ["--horizons", "40", "--planning-action-noise", "0.3"],
    "action noise 1.0": ["--horizons", "40", "--planning-action-noise", "1.0"],
    "no warm start": ["--horizons", "40", "--no-warm-start"],
    "5 CEM rounds": ["--horizons", "40", "--cem-iterations", "5"],
    "N=200 candidates": ["--horizons", "40", "--n-candidates", "200"],
    "H=100": ["--horizons", "100"],
    "C std 1.0": ["--horizons", "40", "--candidate-std", "1.0"],
    "C std 1.0 + noise 0.3": ["--horizons", "40", "--candidate-std", "1.0", "--planning-action-noise", "0.3"],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episode-steps", type=int, default=200)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--out", type=Path, default=Path("results/halfcheetah_trap"))
    args = parser.parse_args()
    common = ["--env", "HalfCheetah-v5", "--episode-steps", str(args.episode_steps), "--out", str(args.out)]
    if args.threads:
        common += ["--threads", str(args.threads)]
    rows = []
    for index, (label, options) in enumerate(VARIANTS.items()):
        (cell,) = horizon_sweep.main([*common, *options, "--name", f"variant_{index}"])
        rows.append({"variant": label, **cell})
        (args.out / f"variant_{index}.csv").unlink()
        (args.out / f"variant_{index}.png").unlink()
    stem = args.out / f"halfcheetah_trap_{args.episode_steps}steps"
    with open(f"{stem}.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=["variant", *horizon_sweep.CSV_FIELDS])
        writer.writeheader()
        writer.writerows({key: row[key] for key in writer.fieldnames} for row in rows)
    plot(rows, Path(f"{stem}.png"), args.episode_steps)
    for row in rows:
        print(f"{row['variant']:26s} return {row['return']:8.1f}   max |pitch| {row['max_abs_root_angle']:.1f} rad")


def plot(rows: list[dict], path: Path, episode_steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [row["variant"] for row in rows]
    fig, (ax_return, ax_pitch) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    ax_return.barh(labels, [row["return"] for row in rows])
    ax_return.set(xlabel=f"return over {episode_steps} steps", title="HalfCheetah-v5, ground-truth CEM-MPC")
    ax_pitch.barh(labels, [row["max_abs_root_angle"] for row in rows], color="tab:orange")
    ax_pitch.axvline(3.1416 / 2, color="gray", linestyle="--", label="pi/2: turned over")
    ax_pitch.set(xlabel="largest |root pitch| (rad)")
    ax_pitch.legend(fontsize=8)
    ax_return.invert_yaxis()
    fig.tight_layout()
    save_figure_atomic(fig, path)


if __name__ == "__main__":
    main()
