"""Resumable runs: sb3_mbrl.train --checkpoint-freq / --resume, and compare continuing an unfinished run."""

import json
import shutil

import numpy as np
import pytest
import yaml
from stable_baselines3.common.monitor import load_results

from sb3_mbrl.common.checkpoints import LATEST, REPLAY_BUFFER, ResumableCheckpointCallback, read_checkpoint
from tests.test_zoo import TINY_PCPMPC, zoo

EPISODES = ["--env-kwargs", "max_episode_steps:32"]
TINY_TD3_VALUE = {**TINY_PCPMPC, "terminal_value": "td3", "value_learning_starts": 64}
TINY_PPO = {"policy": "MlpPolicy", "n_timesteps": 128, "n_envs": 2, "n_steps": 32, "batch_size": 32, "normalize": True}


def train(tmp_path, algo: str, n_timesteps: int, *extra: str, succeed: bool = True):
    args = ["--algo", algo, "--env", "Swimmer-v5", "-conf", "conf.yml", "-f", "logs", "--seed", "3"]
    args += ["-n", str(n_timesteps), "--eval-freq", "64", "--eval-episodes", "1", "--num-threads", "1", *EPISODES]
    return zoo("sb3_mbrl.train", *args, *extra, cwd=tmp_path, succeed=succeed)


@pytest.mark.parametrize(
    "algo, entry",
    [("pcpmpc", TINY_PCPMPC), ("pcpmpc", TINY_TD3_VALUE), ("ppo", TINY_PPO)],
    ids=["pcpmpc", "pcpmpc-td3-value", "ppo-vecnormalize"],
)
def test_a_resumed_run_goes_on_from_its_checkpoint_with_the_same_record(tmp_path, algo, entry):
    (tmp_path / "conf.yml").write_text(yaml.safe_dump({"Swimmer-v5": entry}))
    mpc = algo == "pcpmpc"
    saves = ["--checkpoint-freq", "64", *(["--save-replay-buffer", "-tb", "tb"] if mpc else [])]
    train(tmp_path, algo, 128, *saves)
    run = tmp_path / "logs" / algo / "Swimmer-v5_1"
    first = dict(np.load(run / "evaluations.npz"))  # read now: the resumed run rewrites the file
    checkpoint = read_checkpoint(run)
    assert checkpoint["num_timesteps"] == 128 and sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "128",
        LATEST,
    ]  # only the latest is kept
    kept = {path.name for path in checkpoint["folder"].rglob("*")}
    assert "model.zip" in kept and ("replay_buffer.pkl" in kept) == mpc and ("vecnormalize.pkl" in kept) == (not mpc)
    episodes_before = len(load_results(str(run)))

    result = train(tmp_path, algo, 256, *saves, "--resume")
    assert "Resuming" in result.stdout and not (tmp_path / "logs" / algo / "Swimmer-v5_2").exists()
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [64, 128, 192, 256]  # the same env steps as one run of 256
    np.testing.assert_array_equal(evaluations["results"][:2], first["results"])  # the first sitting's, kept
    assert read_checkpoint(run)["num_timesteps"] == 256
    if mpc:
        from sb3_mbrl import PCPMPC

        model = PCPMPC.load(run / "Swimmer-v5.zip")
        model.load_replay_buffer(run / "replay_buffer.pkl")
        assert model.num_timesteps == 256 and model.replay_buffer.n_transitions > 128  # D kept its first sitting
        assert len(list((tmp_path / "tb" / "Swimmer-v5").iterdir())) == 1  # one TensorBoard run, two sittings
    # the monitor files: both sittings, end to end on the wall-clock (no gap of the time between them)
    monitor = load_results(str(run))
    assert len(monitor) > episodes_before and len(list(run.glob("*.part1.monitor.csv"))) == 2
    assert monitor["t"].is_monotonic_increasing and monitor["t"].max() < 120


# a training job that is asked for a checkpoint (SIGUSR1) at env step `at` and is killed at `killed_at`
STOPPED_JOB = """
import os, signal
from stable_baselines3.common.callbacks import BaseCallback

class StoppedJob(BaseCallback):
    def __init__(self, at, killed_at):
        super().__init__()
        self.at, self.killed_at = at, killed_at

    def _on_step(self):
        if self.num_timesteps == self.at:
            os.kill(os.getpid(), signal.SIGUSR1)
        if self.num_timesteps >= self.killed_at:
            os._exit(3)
        return True
"""


def test_sigusr1_checkpoints_between_evaluations_and_the_resumed_run_keeps_their_steps(tmp_path):
    (tmp_path / "stopped_job.py").write_text(STOPPED_JOB)  # importable: the zoo runs in tmp_path
    job = {**TINY_PCPMPC, "callback": [{"stopped_job.StoppedJob": {"at": 96, "killed_at": 112}}]}
    (tmp_path / "conf.yml").write_text(yaml.safe_dump({"Swimmer-v5": job}))
    saves = ["--checkpoint-freq", "64", "--save-replay-buffer"]
    killed = train(tmp_path, "pcpmpc", 256, *saves, succeed=False)
    assert killed.returncode == 3 and "kill -USR1" in killed.stdout
    run = tmp_path / "logs" / "pcpmpc" / "Swimmer-v5_1"
    checkpoint = read_checkpoint(run)
    assert checkpoint["num_timesteps"] == 96 and checkpoint["evaluations"]["timesteps"] == [64]
    first = dict(np.load(run / "evaluations.npz"))

    (tmp_path / "conf.yml").write_text(yaml.safe_dump({"Swimmer-v5": TINY_PCPMPC}))
    train(tmp_path, "pcpmpc", 256, *saves, "--resume")
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [64, 128, 192, 256]  # the env steps of one uninterrupted run
    np.testing.assert_array_equal(evaluations["results"][:1], first["results"][:1])
    assert read_checkpoint(run)["num_timesteps"] == 256


def test_resume_refuses_what_it_cannot_continue(tmp_path):
    (tmp_path / "conf.yml").write_text(yaml.safe_dump({"Swimmer-v5": TINY_PCPMPC}))
    nothing = train(tmp_path, "pcpmpc", 128, "--resume", succeed=False)
    assert nothing.returncode != 0 and "--resume: no run of pcpmpc on Swimmer-v5" in nothing.stderr
    odd = train(tmp_path, "pcpmpc", 128, "--checkpoint-freq", "96", succeed=False)
    assert "--checkpoint-freq 96 must be a multiple of --eval-freq 64" in odd.stderr
    train(tmp_path, "pcpmpc", 64)
    unsaved = train(tmp_path, "pcpmpc", 128, "--resume", succeed=False)
    assert "has no checkpoint (train it with --checkpoint-freq)" in unsaved.stderr


def test_an_interrupted_checkpoint_leaves_the_previous_one_whole(tmp_path):
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", "Pendulum-v1", n_steps=32, batch_size=32, seed=0)
    callback = ResumableCheckpointCallback(save_freq=16, save_path=tmp_path, run_settings={"eval_freq": 16})
    model.learn(32, callback=callback)
    good = read_checkpoint(tmp_path)
    assert good["num_timesteps"] == 32 and good["eval_freq"] == 16

    def fail_midway(*args, **kwargs):
        raise KeyboardInterrupt  # the job is killed while it writes the next checkpoint

    callback.model.save = fail_midway
    callback.num_timesteps = 48
    with pytest.raises(KeyboardInterrupt):
        callback.save()
    assert read_checkpoint(tmp_path) == good  # latest.json still names the last whole checkpoint
    assert PPO.load(good["folder"] / "model.zip").num_timesteps == 32
    assert sorted(path.name for path in (tmp_path / "checkpoints").iterdir()) == [".48.tmp", "32", LATEST]


def test_a_checkpoint_keeps_the_episodes_under_way_in_its_dataset(tmp_path):
    from stable_baselines3.common.save_util import load_from_pkl

    from tests.test_sb3_contract import make_model

    model = make_model("pcpmpc")  # 20-step episodes, one env
    callback = ResumableCheckpointCallback(save_freq=50, save_path=tmp_path, run_settings={"eval_freq": 50})
    model.learn(60, callback=callback)
    dataset = load_from_pkl(read_checkpoint(tmp_path)["folder"] / REPLAY_BUFFER)
    # every env step up to the checkpoint at 50: two whole episodes and the third's first 10 steps, truncated there
    assert [len(actions) for _, actions, _ in dataset.episodes] == [20, 20, 10] and not any(dataset.terminated)
    np.testing.assert_array_equal(dataset.episodes[2][1], model.replay_buffer.episodes[2][1][:10])
    assert dataset.n_transitions_added == 50
    # D itself went on with that episode whole: it holds the 60 env steps once
    assert [len(actions) for _, actions, _ in model.replay_buffer.episodes] == [20, 20, 20]


def test_compare_continues_an_unfinished_run_from_its_checkpoint(tmp_path, capsys):
    from sb3_mbrl import compare

    (tmp_path / "conf").mkdir()
    (tmp_path / "conf" / "pcpmpc.yml").write_text(yaml.safe_dump({"Swimmer-v5": TINY_PCPMPC}))
    argv = ["--env", "Swimmer-v5", "--algos", "pcpmpc", "--seeds", "1", "--eval-freq", "64", "--eval-episodes", "1"]
    argv += [
        *EPISODES,
        "-f",
        str(tmp_path / "logs"),
        "--out",
        str(tmp_path / "out"),
        "--conf-dir",
        str(tmp_path / "conf"),
    ]
    compare.main([*argv, "--n-timesteps", "64"])
    run = compare.run_dir(tmp_path / "logs", "pcpmpc", "Swimmer-v5", 0)
    first = dict(np.load(run / "evaluations.npz"))
    # a run stopped after its checkpoint at 64 env steps has neither its final model nor wall_clock.json
    (run / "Swimmer-v5.zip").unlink()
    (run / "wall_clock.json").unlink()
    shutil.rmtree(tmp_path / "out" / "runs")  # nor its small results kept in --out
    capsys.readouterr()
    rows = compare.main([*argv, "--n-timesteps", "128"])
    assert "pcpmpc seed 0: resuming from its checkpoint at 64 env steps" in capsys.readouterr().out
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [64, 128]
    np.testing.assert_array_equal(evaluations["results"][:1], first["results"])
    record = json.loads((run / "wall_clock.json").read_text())
    assert record["n_timesteps"] == 128 and record["wall_s"] > read_checkpoint(run)["wall_s"] > 0
    assert rows[0]["env_steps"] == 128 and rows[0]["costs"]["time/planning_s"] > 0


def test_compare_does_not_train_again_a_run_that_finished_meanwhile(tmp_path, capsys):
    from sb3_mbrl import compare

    argv = ["--env", "Swimmer-v5", "--algos", "pcpmpc", "--n-timesteps", "64", "--seeds", "1"]
    args = compare.parse_args([*argv, "-f", str(tmp_path / "logs"), "--out", str(tmp_path / "out")])
    # listed as to train, then finished by another compare on the same -f before its turn came
    folder = compare.run_dir(args.log_folder, "pcpmpc", "Swimmer-v5", 0)
    folder.mkdir(parents=True)
    (folder / "Swimmer-v5.zip").write_bytes(b"the other process's model")
    (folder / "wall_clock.json").write_text(json.dumps({"wall_s": 1.0, "n_timesteps": 64}))
    assert compare.train((args.entries[0], 0), args) == folder
    assert "pcpmpc seed 0: reusing" in capsys.readouterr().out
    assert (folder / "Swimmer-v5.zip").read_bytes() == b"the other process's model"


def test_compare_keeps_each_run_when_it_finishes_so_a_stopped_compare_loses_none(tmp_path, monkeypatch, capsys):
    from sb3_mbrl import compare

    (tmp_path / "conf").mkdir()
    (tmp_path / "conf" / "ppo.yml").write_text(yaml.safe_dump({"Swimmer-v5": TINY_PPO}))
    argv = ["--env", "Swimmer-v5", "--algos", "ppo", "--n-timesteps", "64", "--seeds", "2", "--eval-freq", "64"]
    argv += ["--eval-episodes", "1", *EPISODES, "-f", str(tmp_path / "logs"), "--out", str(tmp_path / "out")]
    argv += ["--conf-dir", str(tmp_path / "conf")]
    train = compare.train

    def stopped_during_seed_1(job, args):
        if job[1] == 1:
            raise KeyboardInterrupt  # the session ends while seed 1 trains
        return train(job, args)

    monkeypatch.setattr(compare, "train", stopped_during_seed_1)
    with pytest.raises(KeyboardInterrupt):
        compare.main(argv)
    runs = tmp_path / "out" / "runs"
    assert compare.kept(runs / "ppo_seed0") and not (runs / "ppo_seed1").exists()
    # a fresh checkout (no -f folder) still has seed 0 to draw
    shutil.rmtree(tmp_path / "logs")
    rows = compare.main([*argv, "--report"])
    assert [(row["algo"], row["seeds"], row["env_steps"]) for row in rows] == [("ppo", 1, 64)]
