"""The rl-zoo3 harness: sb3_mbrl.train / enjoy are the zoo's own commands with PCPMPC registered."""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_mbrl.zoo import check_config, hyperparams_dir

TINY_PCPMPC = {
    "policy": "MlpPolicy",
    "n_envs": 2,
    "n_timesteps": 200,
    "horizon": 10,
    "plan_range": 5,
    "n_candidates": 16,
    "n_elites": 4,
    "n_random_episodes": 1,
    "episodes_per_iteration": 1,
    "n_epochs": 1,
    "policy_kwargs": "dict(net_arch=[32])",
}
SHORT_EPISODES = ["--env-kwargs", "max_episode_steps:50"]
BENCHMARK_CONF = Path(__file__).resolve().parent.parent / "benchmarks" / "conf"
PCPMPC_SWIMMER = ["--algo", "pcpmpc", "--env", "Swimmer-v5"]


def zoo(module: str, *args: str, cwd, succeed: bool = True) -> subprocess.CompletedProcess:
    """Run ``python -m module args`` in ``cwd``; with ``succeed``, assert that it exits 0."""
    result = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=cwd, capture_output=True, text=True, timeout=600, check=False
    )
    if succeed:
        assert result.returncode == 0, result.stderr[-2000:]
    return result


def enjoy_latest(cwd, n_steps: int, *extra: str) -> subprocess.CompletedProcess:
    """The zoo's enjoy on the latest pcpmpc Swimmer-v5 run under ``cwd/logs``."""
    args = [*PCPMPC_SWIMMER, "-f", "logs", "-n", str(n_steps), "--no-render", *extra]
    return zoo("sb3_mbrl.enjoy", *args, cwd=cwd)


def write_config(tmp_path, entries: dict) -> str:
    path = tmp_path / "conf.yml"
    path.write_text(yaml.safe_dump(entries))
    return str(path)


def test_train_save_continue_and_enjoy_pcpmpc(tmp_path):
    conf = write_config(tmp_path, {"Swimmer-v5": TINY_PCPMPC})
    common = [*PCPMPC_SWIMMER, "-f", "logs", "-conf", conf, *SHORT_EPISODES]
    zoo("sb3_mbrl.train", *common, "-n", "200", "--seed", "0", "--save-replay-buffer", cwd=tmp_path)
    run_dir = tmp_path / "logs" / "pcpmpc" / "Swimmer-v5_1"
    assert (run_dir / "Swimmer-v5.zip").exists() and (run_dir / "replay_buffer.pkl").exists()
    again = zoo(
        "sb3_mbrl.train",
        *common,
        "-n",
        "100",
        "-i",
        str(run_dir / "Swimmer-v5.zip"),
        "--save-replay-buffer",
        cwd=tmp_path,
    )
    assert "Loading replay buffer" in again.stdout  # -i restored the trajectory dataset
    enjoy = enjoy_latest(tmp_path, 60, *SHORT_EPISODES)
    assert "Swimmer-v5_2" in enjoy.stdout  # the latest run, the continued one


def test_train_save_continue_and_enjoy_ppo_with_normalization(tmp_path):
    entry = {"policy": "MlpPolicy", "n_timesteps": 128, "n_steps": 64, "batch_size": 64, "normalize": True}
    conf = write_config(tmp_path, {"Swimmer-v5": entry})
    common = ["--algo", "ppo", "--env", "Swimmer-v5", "-f", "logs", "-conf", conf, *SHORT_EPISODES]
    zoo("sb3_mbrl.train", *common, "--seed", "0", cwd=tmp_path)
    run_dir = tmp_path / "logs" / "ppo" / "Swimmer-v5_1"
    assert (run_dir / "Swimmer-v5.zip").exists() and (run_dir / "Swimmer-v5" / "vecnormalize.pkl").exists()
    again = zoo("sb3_mbrl.train", *common, "-n", "64", "-i", str(run_dir / "Swimmer-v5.zip"), cwd=tmp_path)
    assert "Loading saved VecNormalize stats" in again.stdout  # -i continued with the running statistics
    enjoy = zoo(
        "sb3_mbrl.enjoy",
        "--algo",
        "ppo",
        "--env",
        "Swimmer-v5",
        "-f",
        "logs",
        "-n",
        "60",
        "--no-render",
        *SHORT_EPISODES,
        cwd=tmp_path,
    )
    assert "Swimmer-v5_2" in enjoy.stdout and "Episode Length 50" in enjoy.stdout  # the continued run played


def test_params_override_the_yaml_and_save_freq_writes_loadable_checkpoints(tmp_path):
    from sb3_mbrl import PCPMPC

    conf = write_config(tmp_path, {"Swimmer-v5": TINY_PCPMPC})
    args = [*PCPMPC_SWIMMER, "-f", "logs", "-conf", conf, "-n", "200", "--save-freq", "50", "-P", *SHORT_EPISODES]
    result = zoo("sb3_mbrl.train", *args, "-params", "horizon:15", "n_candidates:12", cwd=tmp_path)
    assert "200/200" in result.stdout  # -P: SB3's progress bar, counted in env steps
    run_dir = tmp_path / "logs" / "pcpmpc" / "Swimmer-v5_1"
    saved = dict(yaml.load((run_dir / "Swimmer-v5" / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert saved["horizon"] == 15 and saved["n_candidates"] == 12 and saved["plan_range"] == 5
    # the zoo divides --save-freq by n_envs: a checkpoint every 50 env steps of the 2 envs
    checkpoints = {int(path.stem.split("_")[2]): path for path in run_dir.glob("rl_model_*_steps.zip")}
    assert sorted(checkpoints) == [50, 100, 150, 200]
    model = PCPMPC.load(checkpoints[200], device="cpu")
    assert model.horizon == 15 and model.n_candidates == 12 and model.num_timesteps == 200


def test_ppo_trains_through_the_same_entry_point_with_the_project_v5_entry(tmp_path):
    result = zoo(
        "sb3_mbrl.train",
        "--algo",
        "ppo",
        "--env",
        "Swimmer-v5",
        "-n",
        "256",
        "-f",
        "logs",
        "-params",
        "n_steps:64",
        "batch_size:64",
        cwd=tmp_path,
    )
    assert str(hyperparams_dir() / "ppo.yml") in result.stdout
    saved_text = (tmp_path / "logs/ppo/Swimmer-v5_1/Swimmer-v5/config.yml").read_text()
    saved = yaml.load(saved_text, Loader=yaml.UnsafeLoader)  # the zoo writes an OrderedDict
    assert dict(saved)["gamma"] == 0.9999  # the re-keyed tuned v4 entry, not the zoo's untuned default


TINY_PETS = {
    "policy": "MlpPolicy",
    "n_timesteps": 150,
    "n_envs": 1,
    "n_random_episodes": 1,
    "policy_kwargs": "dict(net_arch=[16])",
}


TINY_VALUE = {**TINY_PCPMPC, "terminal_value": "sac", "value_learning_starts": 50}


@pytest.mark.parametrize("algo, entry", [("pcpmpc", TINY_PCPMPC), ("pets", TINY_PETS), ("pcpmpc_value", TINY_VALUE)])
def test_optimize_runs_one_tiny_trial(tmp_path, algo, entry):
    conf = write_config(tmp_path, {"Swimmer-v5": entry})
    result = zoo(
        "sb3_mbrl.train",
        "--algo",
        algo,
        "--env",
        "Swimmer-v5",
        "-conf",
        conf,
        "-optimize",
        "--n-trials",
        "1",
        # a fixed seed fixes the sampled trial, and so this test's cost: an unseeded draw of PETS's space
        # (horizon x particles x candidates x iterations) ranges 33x, up to minutes on a loaded 2-core CPU
        "--seed",
        "5",
        "-n",
        "150",
        "--n-evaluations",
        "1",
        "--eval-episodes",
        "1",
        "-f",
        "logs",
        *SHORT_EPISODES,
        cwd=tmp_path,
    )
    assert "Trial 0 finished" in result.stderr and "Writing report" in result.stdout


def test_config_with_unknown_env_key_gets_a_clear_error(tmp_path):
    conf = write_config(tmp_path, {"Swimer-v5": TINY_PCPMPC})
    with pytest.raises(ValueError, match=r"unknown env id 'Swimer-v5' \(did you mean 'Swimmer-v5'\?\)"):
        check_config(conf)
    result = zoo("sb3_mbrl.train", *PCPMPC_SWIMMER, "-conf", conf, cwd=tmp_path, succeed=False)
    assert result.returncode != 0 and "unknown env id 'Swimer-v5'" in result.stderr


def test_config_with_a_bad_hyperparameter_gets_a_clear_error(tmp_path):
    conf = write_config(tmp_path, {"Swimmer-v5": {**TINY_PCPMPC, "horizon": 0}})
    result = zoo(
        "sb3_mbrl.train",
        *PCPMPC_SWIMMER,
        "-conf",
        conf,
        "-n",
        "100",
        cwd=tmp_path,
        succeed=False,
    )
    assert result.returncode != 0 and "horizon must be an int >= 1, got 0" in result.stderr


def test_a_checkout_on_pythonpath_finds_its_own_hyperparameter_files(tmp_path):
    # a source tree imported from PYTHONPATH without installing it (a study run from a git worktree) reads the
    # hyperparams/ beside its code, not the installed copy's
    from pathlib import Path

    import sb3_mbrl

    root = Path(sb3_mbrl.__file__).resolve().parent.parent
    checkout = tmp_path / "checkout"
    shutil.copytree(root / "sb3_mbrl", checkout / "sb3_mbrl", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(root / "hyperparams", checkout / "hyperparams")
    shutil.copy(root / "setup.py", checkout / "setup.py")
    code = "import sb3_mbrl.zoo as z; print(z.__file__); print(z.hyperparams_dir())"
    result = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(checkout)},
        capture_output=True,
        text=True,
        check=True,
    )
    module_file, found = result.stdout.split()
    assert Path(module_file).parent == checkout / "sb3_mbrl"
    assert Path(found) == checkout / "hyperparams"
    assert (Path(found) / "pcpmpc_value.yml").is_file()


def test_project_hyperparameter_files_name_only_known_envs():
    for path in hyperparams_dir().glob("*.yml"):
        check_config(path)


def test_ground_truth_mpc_trains_and_enjoys_through_the_zoo_with_the_state_wrapper(tmp_path):
    entry = {"policy": "MlpPolicy", "n_timesteps": 40, "n_envs": 1, "predictor": "mujoco", "horizon": 5}
    entry.update(n_candidates=8, n_elites=2, env_wrapper="sb3_mbrl.common.simulator.PhysicsStateObservation")
    conf = write_config(tmp_path, {"Swimmer-v5": entry})
    episodes = ["--env-kwargs", "max_episode_steps:20"]
    zoo(
        "sb3_mbrl.train",
        *PCPMPC_SWIMMER,
        "-conf",
        conf,
        "-f",
        "logs",
        "--eval-freq",
        "20",
        "--eval-episodes",
        "1",
        *episodes,
        cwd=tmp_path,
    )
    enjoy = enjoy_latest(tmp_path, 30, *episodes)
    assert "Mean episode length: 20.00" in enjoy.stdout  # the saved env_wrapper gave the planner its state


def test_compare_runs_end_to_end_and_reuses_finished_runs(tmp_path, capsys):
    from sb3_mbrl import compare

    conf_dir = tmp_path / "conf"
    conf_dir.mkdir()
    (conf_dir / "pcpmpc.yml").write_text(yaml.safe_dump({"Swimmer-v5": TINY_PCPMPC}))
    ppo = {"policy": "MlpPolicy", "n_timesteps": 200, "n_steps": 64, "batch_size": 64}
    (conf_dir / "ppo.yml").write_text(yaml.safe_dump({"Swimmer-v5": ppo}))
    pets = {**TINY_PETS, "horizon": 5, "ensemble_size": 2, "n_particles": 2, "n_candidates": 8, "n_elites": 2}
    (conf_dir / "pets.yml").write_text(yaml.safe_dump({"Swimmer-v5": pets}))
    # a predictor variant: PCPMPC with the one-step ACP, from a file of its own, drawn under its own label
    (conf_dir / "acp.yml").write_text(yaml.safe_dump({"Swimmer-v5": {**TINY_PCPMPC, "plan_range": 1}}))
    acp = f"acp=pcpmpc:{conf_dir / 'acp.yml'}"
    argv = ["--env", "Swimmer-v5", "--algos", "pcpmpc", acp, "pets", "ppo", "--n-timesteps", "128", "--seeds", "1"]
    argv += ["--first-seed", "1", "--eval-freq", "64"]
    argv += ["--eval-episodes", "2", "--n-eval-envs", "2", "--env-kwargs", "max_episode_steps:30"]
    argv += ["-f", str(tmp_path / "logs"), "--out", str(tmp_path / "out"), "--conf-dir", str(conf_dir)]
    rows = compare.main(argv)
    assert [row["algo"] for row in rows] == ["pcpmpc", "acp", "pets", "ppo"]
    assert all(row["env_steps"] >= 128 for row in rows)
    acp_run = compare.run_dir(tmp_path / "logs", "acp", "Swimmer-v5", 1, algo="pcpmpc")
    assert dict(yaml.unsafe_load((acp_run / "Swimmer-v5" / "config.yml").read_text()))["plan_range"] == 1
    assert (tmp_path / "out" / "compare.png").exists()
    markdown = (tmp_path / "out" / "compare.md").read_text()
    assert "| pcpmpc | 1 |" in markdown
    # where the MPC runs' time went, read from their TensorBoard events; none for PPO
    costs = {row["algo"]: row["costs"] for row in rows}
    assert costs["ppo"] == {} and set(costs["pcpmpc"]) == {
        "time/planning_s",
        "time/fit_s",
        "time/env_s",
        "train/dataset_mb",
    }
    assert all(value > 0 for value in costs["pcpmpc"].values()) and "| pets |" in markdown.split("D (MB)")[1]
    # no actor to evaluate alone in any of these runs: checked once, recorded as None, no such table
    pcpmpc_run = compare.run_dir(tmp_path / "logs", "pcpmpc", "Swimmer-v5", 1)
    assert json.loads((pcpmpc_run / "wall_clock.json").read_text())["actor_return"] is None
    assert all(row["actor"] is None for row in rows) and "actor alone" not in markdown
    for algo in ("pcpmpc", "pets", "ppo"):  # seed 1 only, both eval episodes at every evaluation
        evaluations = np.load(compare.run_dir(tmp_path / "logs", algo, "Swimmer-v5", 1) / "evaluations.npz")
        assert evaluations["results"].shape[1] == 2 and evaluations["ep_lengths"].min() == 30
    capsys.readouterr()
    compare.main(argv)
    assert capsys.readouterr().out.count("reusing") == 4
    longer = [*argv]
    longer[longer.index("--n-timesteps") + 1] = "256"
    with pytest.raises(ValueError, match="holds a finished run of 128 env steps, not --n-timesteps 256"):
        compare.main(longer)
    # --report draws the finished runs whatever the asked budget, and skips seeds that never ran
    reported = compare.main([*longer, "--report", "--seeds", "2", "--first-seed", "0"])
    assert [(row["algo"], row["seeds"]) for row in reported] == [("pcpmpc", 1), ("acp", 1), ("pets", 1), ("ppo", 1)]
    # the small results kept in --out/runs stand in for a -f folder that is gone: reused and drawn the same
    kept = tmp_path / "out" / "runs" / "acp_seed1"
    assert {"evaluations.csv", "wall_clock.json"} <= {path.name for path in kept.iterdir()}
    assert list(kept.glob("*monitor.csv"))
    shutil.rmtree(tmp_path / "logs")
    capsys.readouterr()
    assert compare.main(argv) == rows
    assert capsys.readouterr().out.count("reusing") == 4
    assert compare.main([*argv, "--report"]) == rows


def test_compare_reports_the_value_guided_actor_alone_on_the_same_protocol(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_mbrl import PCPMPC, compare

    conf_dir = tmp_path / "conf"
    conf_dir.mkdir()
    tiny = {**TINY_PCPMPC, "terminal_value": "td3", "value_learning_starts": 64}
    (conf_dir / "pcpmpc_value.yml").write_text(yaml.safe_dump({"Swimmer-v5": tiny}))
    argv = ["--env", "Swimmer-v5", "--algos", "pcpmpc_value", "--n-timesteps", "128", "--seeds", "1"]
    argv += ["--first-seed", "1", "--eval-freq", "64", "--eval-episodes", "2", "--n-eval-envs", "2"]
    argv += ["--env-kwargs", "max_episode_steps:30", "--conf-dir", str(conf_dir)]
    argv += ["-f", str(tmp_path / "logs"), "--out", str(tmp_path / "out")]
    rows = compare.main(argv)
    run = compare.run_dir(tmp_path / "logs", "pcpmpc_value", "Swimmer-v5", 1)
    recorded = json.loads((run / "wall_clock.json").read_text())["actor_return"]
    # the final model's TD3 actor, no planning, on the eval protocol's envs (seeded as the zoo seeds them)
    model = PCPMPC.load(run / "Swimmer-v5.zip", device="cpu")
    envs = make_vec_env("Swimmer-v5", n_envs=2, seed=1, env_kwargs={"max_episode_steps": 30})
    expected, _ = evaluate_policy(model.actor_model, envs, n_eval_episodes=2, deterministic=True)
    assert recorded == pytest.approx(expected, rel=1e-6)
    assert rows[0]["actor"] == (pytest.approx(expected, rel=1e-6), 0.0, 1)
    assert f"| pcpmpc_value | 1 | {expected:.1f} ± 0.0 |" in (tmp_path / "out" / "compare.md").read_text()
    kept = tmp_path / "out" / "runs" / "pcpmpc_value_seed1" / "wall_clock.json"
    assert json.loads(kept.read_text())["actor_return"] == recorded  # kept with the run's small results

    # benchmarks/actor_regularization.py on the same run: the planner at the lambda it trained with (0) is the final
    # model's own evaluation on the same envs, the actor alone the harness's number (lambda's effect on the planner:
    # test_values.py)
    planner_envs = make_vec_env("Swimmer-v5", n_envs=2, seed=1, env_kwargs={"max_episode_steps": 30})
    planner, _ = evaluate_policy(PCPMPC.load(run / "Swimmer-v5.zip", device="cpu"), planner_envs, 2, deterministic=True)
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "actor_regularization.py"
    command = [sys.executable, str(script), "--env", "Swimmer-v5", "-f", str(tmp_path / "logs"), "--seeds", "1"]
    command += ["--lambdas", "0", "1000", "--eval-episodes", "2", "--out", str(tmp_path / "lambdas")]
    subprocess.run(command, check=True, capture_output=True, env={**os.environ, "CUDA_VISIBLE_DEVICES": ""})
    with open(tmp_path / "lambdas" / "actor_regularization.csv") as file:
        returns = {row["setting"]: float(row["mean_return"]) for row in csv.DictReader(file)}
    assert returns["planner, lambda 0"] == pytest.approx(planner, abs=0.05)
    assert returns["actor alone"] == pytest.approx(expected, abs=0.05)
    assert set(returns) == {"planner, lambda 0", "planner, lambda 1000", "actor alone"}
    assert (tmp_path / "lambdas" / "actor_regularization.png").stat().st_size > 0
    # --model: another model of the run (here a copy of the final one, as of a checkpoint), under --name
    shutil.copy(run / "Swimmer-v5.zip", tmp_path / "copy.zip")
    command.remove("1000")
    command += ["--model", str(tmp_path / "copy.zip"), "--name", "copy"]
    subprocess.run(command, check=True, capture_output=True, env={**os.environ, "CUDA_VISIBLE_DEVICES": ""})
    with open(tmp_path / "lambdas" / "copy.csv") as file:
        copied = {row["setting"]: float(row["mean_return"]) for row in csv.DictReader(file)}
    assert copied == {"planner, lambda 0": returns["planner, lambda 0"], "actor alone": returns["actor alone"]}
    # --series: such CSVs of one seed's models drawn over training; a CSV that is not there is named in the error
    series = [sys.executable, str(script), "--env", "Swimmer-v5", "--out", str(tmp_path / "lambdas")]
    csvs = [str(tmp_path / "lambdas" / name) for name in ("actor_regularization.csv", "copy.csv")]
    subprocess.run(series + ["--series", *csvs, "--name", "series"], check=True)
    assert (tmp_path / "lambdas" / "series.png").stat().st_size > 0
    failed = subprocess.run(series + ["--series", csvs[1], "absent.csv"], check=False, capture_output=True, text=True)
    assert failed.returncode == 2 and "absent.csv" in failed.stderr


def test_git_ignore_keeps_compare_results_and_drops_generated_runs():
    # what .gitignore commits of a compare study: the MPC runs' small results under results/<study>/runs/ (resumable
    # from a fresh clone), compare.md/png everywhere; what it keeps local: the 1M study's runs, PPO's runs, SB3's
    # monitor logs, TensorBoard folders named runs/
    root = Path(__file__).resolve().parents[1]
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")

    def ignored(path: str) -> bool:
        check = subprocess.run(["git", "check-ignore", "-q", "--no-index", path], check=False, cwd=root)
        assert check.returncode in (0, 1), check
        return check.returncode == 0

    assert not ignored("results/compare_study/runs/pcpmpc_seed0/evaluations.csv")
    assert not ignored("results/compare_study/runs/pcpmpc_seed0/wall_clock.json")
    assert not ignored("results/paper_scale/compare_HalfCheetah-v5_1M/compare.md")
    assert not ignored("results/paper_scale/compare_HalfCheetah-v5_1M/compare.png")
    assert ignored("results/paper_scale/compare_HalfCheetah-v5_1M/runs/pcpmpc_seed0/evaluations.csv")
    assert ignored("results/compare_study/runs/ppo_seed0/evaluations.csv")
    assert ignored("results/compare_study/runs/pcpmpc_seed0/0.monitor.csv")
    assert ignored("runs/tb/events")


def test_compare_entries_are_algos_shipped_variants_or_labelled_files(tmp_path):
    from sb3_mbrl.compare import Entry, parse_entry

    assert parse_entry("ppo") == Entry("ppo", "ppo")
    assert parse_entry("pcpmpc-rnn") == Entry("pcpmpc-rnn", "pcpmpc", hyperparams_dir() / "pcpmpc-rnn.yml")
    own = tmp_path / "mine.yml"
    own.write_text("Swimmer-v5: {}\n")
    assert parse_entry(f"mine=pets:{own}") == Entry("mine", "pets", own)
    with pytest.raises(ValueError, match="neither an algo .* nor a variant in hyperparams/ .*'pcpmpc-acp'"):
        parse_entry("pcpmpc-nonexistent")
    with pytest.raises(ValueError, match="LABEL=ALGO:FILE.yml needs .* an existing hyperparameter file"):
        parse_entry(f"mine=pets:{tmp_path / 'missing.yml'}")


def test_tensorboard_gets_losses_horizon_error_planning_time_and_return(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    entry = {**TINY_PCPMPC, "n_timesteps": 400, "n_random_episodes": 2, "episodes_per_iteration": 2}
    conf = write_config(tmp_path, {"Swimmer-v5": {**entry, "validation_fraction": 0.5}})
    zoo("sb3_mbrl.train", *PCPMPC_SWIMMER, "-conf", conf, "-f", "logs", "-tb", "tb", *SHORT_EPISODES, cwd=tmp_path)
    (events,) = (tmp_path / "tb").glob("Swimmer-v5/PCPMPC_1/events.out.tfevents.*")
    accumulator = EventAccumulator(str(events))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    wanted = {"train/loss", "train/val_loss", "train/val_horizon_state_error", "rollout/planning_ms_per_step"}
    assert wanted | {"rollout/ep_rew_mean"} <= tags


def test_project_mpc_entries_build_their_planner():
    """Every entry of the project's PCPMPC and PETS files builds, with the planner and planner settings it names."""
    from sb3_mbrl import PCPMPC, PETS
    from sb3_mbrl.common.planners import PLANNERS
    from sb3_mbrl.common.policies import PREDICTORS
    from sb3_mbrl.zoo import model_kwargs

    files = {"pcpmpc.yml": PCPMPC, "pcpmpc-paper.yml": PCPMPC, "pets.yml": PETS, "pets-paper.yml": PETS}
    files.update({"pcpmpc-acp.yml": PCPMPC, "pcpmpc-rnn.yml": PCPMPC, "pcpmpc-rnn-tbptt.yml": PCPMPC})
    for name, algorithm in files.items():
        entries = yaml.safe_load((hyperparams_dir() / name).read_text())
        for env_id, entry in entries.items():
            kwargs = model_kwargs(entry)
            model = algorithm("Swimmer-v5" if env_id == "default" else env_id, **kwargs)
            assert model.planner_class is PLANNERS[entry.get("planner", "cem")], (name, env_id)
            assert model.predictor_class is PREDICTORS[entry.get("predictor", "pe_pcp" if algorithm is PETS else "pcp")]
            if name in ("pcpmpc-acp.yml", "pcpmpc-rnn.yml", "pcpmpc-rnn-tbptt.yml"):
                assert model.predictor.plan_range == 1, (name, env_id)
            if name.startswith("pcpmpc-rnn"):
                assert model.predictor.epoch_size == ("transitions" if "tbptt" in name else "starts"), (name, env_id)
            planner_kwargs = kwargs.get("policy_kwargs", {}).get("planner_kwargs", {})
            for key, value in planner_kwargs.items():
                assert getattr(model.planner, key) == value, (name, env_id, key)


def test_the_1m_configuration_is_pcpmpc_yml_with_the_long_run_fit_schedule():
    project = yaml.safe_load((hyperparams_dir() / "pcpmpc.yml").read_text())
    long_run = BENCHMARK_CONF / "pcpmpc_1m" / "pcpmpc.yml"
    for env_id, entry in yaml.safe_load(long_run.read_text()).items():
        assert entry.pop("fit_schedule") == "per_step" and entry.pop("n_timesteps") == 1e6
        assert entry == {key: value for key, value in project[env_id].items() if key != "n_timesteps"}, env_id


def test_the_truncated_bptt_rnn_is_pcpmpc_rnn_yml_with_epochs_of_transitions():
    rnn = yaml.safe_load((hyperparams_dir() / "pcpmpc-rnn.yml").read_text())
    for env_id, entry in yaml.safe_load((hyperparams_dir() / "pcpmpc-rnn-tbptt.yml").read_text()).items():
        policy_kwargs = eval(entry.pop("policy_kwargs"))
        assert policy_kwargs.pop("predictor_kwargs") == {"epoch_size": "transitions"}, env_id
        expected = dict(rnn[env_id])
        assert policy_kwargs == (eval(expected.pop("policy_kwargs")) if "policy_kwargs" in expected else {}), env_id
        assert entry == expected, env_id


def test_the_no_arc_configuration_is_pcpmpc_value_yml_without_actor_regularization():
    project = yaml.safe_load((hyperparams_dir() / "pcpmpc_value.yml").read_text())
    earlier = BENCHMARK_CONF / "pcpmpc_value_no_arc" / "pcpmpc_value.yml"
    for env_id, entry in yaml.safe_load(earlier.read_text()).items():
        assert project[env_id].pop("actor_regularization") == 10.0 and entry == project[env_id], env_id


def test_demo_reads_the_swimmer_entry_as_the_zoo_does():
    from sb3_mbrl import PCPMPC
    from sb3_mbrl.demo import zoo_settings

    settings = zoo_settings("Swimmer-v5")
    assert isinstance(settings.get("policy_kwargs", {}), dict) and "n_timesteps" not in settings
    model = PCPMPC("Swimmer-v5", **settings)
    assert model.plan_range == settings["plan_range"] and model.horizon == settings["horizon"]
    assert zoo_settings("Hopper-v5") == {}  # no entry: the package defaults


@pytest.mark.parametrize("algo, gamma", [("sac", 0.999), ("td3", 0.9999)])
def test_sac_and_td3_train_through_the_same_entry_point_with_the_project_v5_entries(tmp_path, algo, gamma):
    args = ["--algo", algo, "--env", "Swimmer-v5", "-n", "200", "-f", "logs", "-params", "learning_starts:100"]
    result = zoo("sb3_mbrl.train", *args, "batch_size:32", *SHORT_EPISODES, cwd=tmp_path)
    assert str(hyperparams_dir() / f"{algo}.yml") in result.stdout
    saved_text = (tmp_path / f"logs/{algo}/Swimmer-v5_1/Swimmer-v5/config.yml").read_text()
    assert dict(yaml.load(saved_text, Loader=yaml.UnsafeLoader))["gamma"] == gamma  # the zoo's tuned v4 entry


def test_value_guided_pcpmpc_trains_from_its_own_hyperparameter_file(tmp_path):
    from sb3_mbrl import PCPMPC

    small = ["n_envs:2", "plan_range:5", "horizon:10", "n_candidates:16", "n_random_episodes:1"]
    small += ["episodes_per_iteration:2", "n_epochs:1", "value_learning_starts:50", "policy_kwargs:dict(net_arch=[16])"]
    args = ["--algo", "pcpmpc_value", "--env", "Swimmer-v5", "-n", "600", "-f", "logs", "-params", *small]
    result = zoo("sb3_mbrl.train", *args, *SHORT_EPISODES, cwd=tmp_path)
    assert str(hyperparams_dir() / "pcpmpc_value.yml") in result.stdout
    model = PCPMPC.load(tmp_path / "logs/pcpmpc_value/Swimmer-v5_1/Swimmer-v5.zip", device="cpu")
    assert model.terminal_value == "td3" and model.value_kwargs["gamma"] == 0.9999 and model.policy.uses_value


def test_value_search_space_gives_settings_pcpmpc_accepts():
    import optuna

    from sb3_mbrl import PCPMPC
    from sb3_mbrl.zoo import sample_pcpmpc_value_params
    from tests.test_sb3_contract import point_mass

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    learners = set()
    for _ in range(30):
        params = sample_pcpmpc_value_params(study.ask(), n_actions=1, n_envs=1, additional_args={})
        learners.add(params["terminal_value"])
        PCPMPC("MlpPolicy", point_mass(), **params)
    assert learners == {"sac", "td3", "td"}
