"""The model study: the PPO dataset, predictions at every step, the Fig. 5 command and the online cells (Figs. 3, 6)."""

import csv
import json

import numpy as np
import pytest
import torch as th

from sb3_mbrl.common.predictors import PlanConditionalPredictor
from sb3_mbrl.experiments import accuracy_vs_reward, prediction_accuracy, range_horizon
from sb3_mbrl.experiments.ppo_dataset import PPODataset, XProgress, collect, predict_every_step, validation_windows


@pytest.fixture(scope="module")
def dataset_folder(tmp_path_factory):
    """A PPO trained 128 steps with checkpoints (policy + VecNormalize) at 64 and 128, two episodes of each."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    folder = tmp_path_factory.mktemp("model_study")
    env = VecNormalize(make_vec_env("Swimmer-v5", n_envs=1, env_kwargs=dict(max_episode_steps=40)))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, policy_kwargs=dict(net_arch=[16]))
    callback = CheckpointCallback(64, str(folder / "ppo" / "checkpoints"), save_vecnormalize=True)
    model.learn(128, callback=callback)
    dataset = collect(folder / "ppo" / "checkpoints", "Swimmer-v5", 2, validation_fraction=0.5, seed=0)
    dataset.save(folder / "dataset.pkl")
    return folder


def test_the_dataset_holds_each_checkpoints_episodes_with_the_simulators_x(dataset_folder):
    dataset = PPODataset.load(dataset_folder / "dataset.pkl")
    assert dataset.checkpoint_steps == [64, 64, 128, 128] and len(dataset.buffer) == 4
    assert sum(dataset.buffer.is_validation) == 2
    x_progress = XProgress("Swimmer-v5")
    for (states, actions, rewards), xs, total in zip(
        dataset.buffer.episodes, dataset.x_positions, dataset.episode_returns
    ):
        assert len(xs) == len(states) == 1001 and np.abs(actions).max() <= 1.0
        assert rewards.sum() == pytest.approx(total, rel=1e-5)
        # the distance travelled read off the rewards is the simulator's
        np.testing.assert_allclose(x_progress(rewards, actions[:, None]), np.diff(xs), atol=1e-5)
    states, actions, xs = validation_windows(dataset, 30, 8, np.random.default_rng(0))
    assert states.shape == (8, 31, 8) and actions.shape == (8, 30, 2) and xs.shape == (8, 31)


def test_x_progress_refuses_an_env_whose_reward_is_not_forward_minus_control():
    with pytest.raises(ValueError, match="--env Hopper-v5: the distance travelled is read off the predicted return"):
        XProgress("Hopper-v5")


def test_predictions_at_every_step_are_f_h_of_the_plans_first_k_actions():
    th.manual_seed(0)
    predictor = PlanConditionalPredictor(3, 2, plan_range=5, horizon=12, net_arch=[16], intermediate_lengths="all")
    states, plans = th.randn(4, 3), th.rand(4, 12, 2) * 2 - 1
    predicted_states, predicted_returns = predict_every_step(predictor, states, plans)
    assert predicted_states.shape == (4, 12, 3) and predicted_returns.shape == (4, 12)
    for k in range(1, 13):
        with th.no_grad():
            rollout = predictor.rollout(states, plans[:, :k])
        th.testing.assert_close(predicted_states[:, k - 1], rollout.final_states[:, 0])
        th.testing.assert_close(predicted_returns[:, k - 1], rollout.returns[:, 0])


def test_intermediate_lengths_all_trains_every_chunk_length():
    predictor = PlanConditionalPredictor(3, 2, plan_range=4, horizon=8, intermediate_lengths="all")
    assert sorted(set(predictor.window_lengths)) == [1, 2, 3, 4]
    assert predictor.window_lengths.count(4) == 3  # R in half the windows
    with pytest.raises(ValueError, match="intermediate_lengths must be 'horizon' or 'all', got 'some'"):
        PlanConditionalPredictor(3, 2, intermediate_lengths="some")


def test_prediction_accuracy_trains_every_model_equally_and_writes_errors_and_cost(dataset_folder, tmp_path):
    argv = ["--env", "Swimmer-v5", "--models", "acp", "rnn", "pcp5", "--gradient-steps", "30", "--batch-size", "16"]
    argv += ["--max-steps", "20", "--bptt-steps", "20", "--eval-windows", "16", "--cost-plans", "64"]
    argv += ["--net-arch", "16", "-f", str(dataset_folder), "--out", str(tmp_path)]
    summary = prediction_accuracy.main(argv)
    assert [summary[name]["applications"] for name in ("acp", "rnn", "pcp5")] == [20, 20, 4]
    with open(tmp_path / "errors.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 3 * 20 and {row["model"] for row in rows} == {"acp", "rnn", "pcp5"}
    assert all(np.isfinite(float(row["x_error"])) and float(row["state_error"]) > 0 for row in rows)
    assert (tmp_path / "prediction_accuracy.png").exists()
    # trained models are kept and reused; other settings train again
    saved = th.load(dataset_folder / "models" / "rnn.pt", weights_only=False)
    assert saved["settings"]["gradient_steps"] == 30
    assert prediction_accuracy.main(argv)["rnn"]["train_s"] == pytest.approx(summary["rnn"]["train_s"])
    with pytest.raises(SystemExit):
        prediction_accuracy.main([*argv, "--models", "pcp"])


def test_prediction_accuracy_trains_each_model_until_its_held_out_loss_stops_improving(dataset_folder, tmp_path):
    argv = ["--env", "Swimmer-v5", "--models", "acp", "rnn", "pcp5", "--gradient-steps", "20", "--batch-size", "16"]
    argv += ["--max-steps", "20", "--bptt-steps", "20", "--eval-windows", "16", "--cost-plans", "64"]
    argv += ["--net-arch", "16", "-f", str(dataset_folder), "--out", str(tmp_path)]
    argv += ["--patience", "2", "--eval-every", "10", "--max-gradient-steps", "300"]
    summary = prediction_accuracy.main(argv)
    args = prediction_accuracy.parse_args(argv)
    dataset = PPODataset.load(dataset_folder / "dataset.pkl")
    with open(tmp_path / "held_out_loss.csv") as file:
        rows = list(csv.DictReader(file))
    for name in ("acp", "rnn", "pcp5"):
        history = [(int(row["step"]), float(row["held_out_loss"])) for row in rows if row["model"] == name]
        steps, losses = zip(*history)
        assert steps[0] == 20 and all(b - a == 10 for a, b in zip(steps, steps[1:]))  # from --gradient-steps on
        # kept: the parameters of the best evaluation (an improvement of at least 1% over the one before)
        best = summary[name]["gradient_steps"]
        assert best in steps and losses[steps.index(best)] <= min(losses) / 0.99
        # stopped after 2 evaluations without one, or at --max-gradient-steps
        assert steps[-1] == 300 or steps[-1] - best == 20
        predictor = prediction_accuracy.make_predictor(name, dataset.buffer.obs_dim, dataset.buffer.act_dim, args)
        predictor.load_state_dict(th.load(dataset_folder / "models" / f"{name}.pt", weights_only=False)["state_dict"])
        assert prediction_accuracy.held_out_loss(predictor, dataset, args) == pytest.approx(losses[steps.index(best)])
    with pytest.raises(SystemExit):
        prediction_accuracy.main([*argv, "--max-gradient-steps", "10"])


def test_an_interrupted_training_goes_on_from_its_last_evaluation_to_the_same_model(
    dataset_folder, tmp_path, monkeypatch
):
    argv = ["--env", "Swimmer-v5", "--models", "rnn", "--gradient-steps", "20", "--batch-size", "16"]
    argv += [
        "--max-steps",
        "20",
        "--bptt-steps",
        "20",
        "--eval-windows",
        "16",
        "--cost-plans",
        "64",
        "--net-arch",
        "16",
    ]
    argv += ["--patience", "3", "--eval-every", "10", "--max-gradient-steps", "200"]
    for run in ("whole", "interrupted"):
        (tmp_path / run).mkdir()
        (tmp_path / run / "dataset.pkl").write_bytes((dataset_folder / "dataset.pkl").read_bytes())
    whole = prediction_accuracy.main([*argv, "-f", str(tmp_path / "whole"), "--out", str(tmp_path / "whole_out")])

    evaluate, calls = prediction_accuracy.held_out_loss, []

    def interrupted_at_the_third_evaluation(*args):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return evaluate(*args)

    run = [*argv, "-f", str(tmp_path / "interrupted"), "--out", str(tmp_path / "interrupted_out")]
    monkeypatch.setattr(prediction_accuracy, "held_out_loss", interrupted_at_the_third_evaluation)
    with pytest.raises(KeyboardInterrupt):
        prediction_accuracy.main(run)
    progress = th.load(tmp_path / "interrupted" / "models" / "rnn.progress.pt", weights_only=False)
    assert progress["step"] == 30 and [step for step, _ in progress["held_out"]] == [20, 30]
    assert not (tmp_path / "interrupted" / "models" / "rnn.pt").exists()
    monkeypatch.setattr(prediction_accuracy, "held_out_loss", evaluate)
    resumed = prediction_accuracy.main(run)
    assert not (tmp_path / "interrupted" / "models" / "rnn.progress.pt").exists()
    assert resumed["rnn"]["gradient_steps"] == whole["rnn"]["gradient_steps"]
    for name in ("errors.csv", "training_loss.csv", "held_out_loss.csv"):
        assert (tmp_path / "interrupted_out" / name).read_text() == (tmp_path / "whole_out" / name).read_text()
    models = [th.load(tmp_path / run / "models" / "rnn.pt", weights_only=False) for run in ("whole", "interrupted")]
    for key, value in models[0]["state_dict"].items():
        assert th.equal(value, models[1]["state_dict"][key]), key


def test_online_cells_record_errors_and_returns_per_fit_and_are_shared(dataset_folder, tmp_path, capsys):
    common = ["--env", "Swimmer-v5", "--n-timesteps", "12000", "--error-horizon", "50"]
    common += ["--dataset-folder", str(dataset_folder), "-f", str(tmp_path / "logs")]
    rows = accuracy_vs_reward.main(
        [*common, "--models", "pcp50", "--horizon", "50", "--seeds", "1", "--out", str(tmp_path / "fig6")]
    )
    # 8 random episodes (5 asked, 4 envs in step), then one fit and one episode per env with that model
    assert [(row["fit"], row["env_steps"], row["n_episodes"]) for row in rows] == [(1, 8000, 4)]
    (cell,) = (tmp_path / "logs" / "cells").glob("*.json")
    record = json.loads(cell.read_text())
    assert record["final_return"] == rows[0]["return"] and np.isfinite(rows[0]["x_error"])
    assert (tmp_path / "fig6" / "accuracy_vs_reward.png").exists()
    capsys.readouterr()
    cells = range_horizon.main([*common, "--ranges", "50", "--horizons", "50", "--out", str(tmp_path / "fig3")])
    assert "final return" not in capsys.readouterr().out  # the cell was reused, not run again
    assert cells[0]["return"] == record["final_return"] and (tmp_path / "fig3" / "range_horizon.png").exists()
    # --report draws the finished cells and runs none
    reported = range_horizon.main(
        [*common, "--ranges", "10", "50", "--horizons", "50", "--report", "--out", str(tmp_path / "report")]
    )
    assert [(row["range"], row["horizon"]) for row in reported] == [(50, 50)]


def test_fit_error_callback_returns_are_the_episodes_of_the_fitted_model():
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_mbrl import PCPMPC
    from sb3_mbrl.experiments.model_study import FitErrorCallback

    env = make_vec_env("Swimmer-v5", n_envs=2, seed=0, env_kwargs=dict(max_episode_steps=30))
    model = PCPMPC(
        env=env,
        plan_range=5,
        horizon=10,
        n_candidates=8,
        n_elites=2,
        n_random_episodes=2,
        episodes_per_iteration=2,
        n_epochs=1,
        seed=0,
        policy_kwargs=dict(net_arch=[16]),
    )
    windows = (np.zeros((3, 11, 8), np.float32), np.zeros((3, 10, 2), np.float32), np.zeros((3, 11)))
    callback = FitErrorCallback(windows, XProgress("Swimmer-v5"), np.ones(8), horizon=10)
    model.learn(150, callback=callback)
    returns = [info["r"] for info in model.ep_info_buffer]
    # episodes 1-2 random, then two iterations of one episode per env (the last one cut by the budget)
    assert [row["fit"] for row in callback.rows] == [1, 2] and callback.rows[0]["n_episodes"] == 2
    assert callback.rows[0]["return"] == pytest.approx(np.mean(returns[2:4]))
    assert "return" not in callback.rows[1]  # its episodes never ended


def test_a_cell_another_process_runs_is_left_to_it(dataset_folder, tmp_path):
    import os
    import subprocess

    from sb3_mbrl.experiments.model_study import Cell, _running_elsewhere, run_cell

    cell = Cell("Swimmer-v5", "pcp", 50, 50, 0, 12000)
    lock = tmp_path / "cells" / f"{cell.key}.running"
    lock.parent.mkdir()
    lock.write_text(str(os.getppid()))  # a live process, not this one
    assert run_cell(cell, tmp_path, PPODataset.load(dataset_folder / "dataset.pkl"), 50) is None
    finished = subprocess.Popen(["true"])
    finished.wait()
    lock.write_text(str(finished.pid))  # a killed run's marker: stale
    assert not _running_elsewhere(lock)


def test_a_lock_of_another_host_is_alive_while_touched(tmp_path):
    import os
    import time

    from sb3_mbrl.experiments import model_study

    lock = tmp_path / "cell.running"
    lock.write_text("another-node 12345")  # a Ray task on another node of a cluster, on shared storage
    assert model_study._running_elsewhere(lock)
    stale = time.time() - model_study.LOCK_STALE_SECONDS - 1
    os.utime(lock, (stale, stale))  # its run died without removing it: stale
    assert not model_study._running_elsewhere(lock)
    lock.write_text(f"{os.uname().nodename} {os.getpid()}")  # this process's own lock
    assert not model_study._running_elsewhere(lock)
