"""Independent tasks on Ray (compare's trainings, sweep cells) and optuna studies shared by several workers."""

import os
import signal
import subprocess
import sys
import warnings

import numpy as np
import pytest
import yaml

from sb3_mbrl.common.distributed import Resources, TasksFailed, run_tasks
from tests.test_zoo import SHORT_EPISODES, TINY_PCPMPC, write_config

# one local Ray per test process: under pytest-xdist (-n) these tests share one worker
pytestmark = pytest.mark.xdist_group("ray")

RAY_MISSING = 'Ray is not installed: pip install -e ".[distributed]" (.ci/run installs it)'


@pytest.fixture(scope="module")
def ray():
    ray = pytest.importorskip("ray", reason=RAY_MISSING)
    # test functions travel by value (the workers need not import tests/)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


def doubled_unless_told_otherwise(task: str, suffix: str) -> str:
    if task == "killed":  # the worker dies (as under the OOM killer or a preempted node)
        os.kill(os.getpid(), signal.SIGKILL)
    if task == "fails":
        raise ValueError("this task fails")
    return task * 2 + suffix


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failed_task_loses_only_itself(jobs, ray, capsys):
    tasks = ["a", "fails", "b"] if jobs == 1 else ["a", "killed", "fails", "b", "c"]
    results, failed = {}, None
    try:
        for task, result in run_tasks(
            doubled_unless_told_otherwise, tasks, Resources(jobs=jobs), shared={"suffix": "!"}
        ):
            results[task] = result
    except TasksFailed as error:
        failed = error
    good = [task for task in tasks if task not in ("killed", "fails")]
    assert results == {task: task * 2 + "!" for task in good}
    assert sorted(description for description, _ in failed.failures) == sorted(set(tasks) - set(good))
    assert "ValueError: this task fails" in str(failed)
    out = capsys.readouterr().out + capsys.readouterr().err
    assert all(f"{task}: finished in" in out for task in good) and "fails: FAILED" in out


def test_jobs_above_one_without_ray_says_how_to_install(monkeypatch, capsys):
    from sb3_mbrl import compare
    from sb3_mbrl.common import distributed

    monkeypatch.setattr(distributed, "ray_installed", lambda: False)
    with pytest.raises(SystemExit):
        compare.parse_args(["--env", "Swimmer-v5", "--jobs", "2"])
    assert 'pip install -e ".[distributed]"' in capsys.readouterr().err
    assert compare.parse_args(["--env", "Swimmer-v5", "--jobs", "1"]).resources == Resources()
    with pytest.raises(SystemExit):
        compare.parse_args(["--env", "Swimmer-v5", "--jobs", "0"])
    assert "--jobs must be >= 1, got 0" in capsys.readouterr().err


def test_compare_on_local_ray_trains_the_runs_of_one_job_and_loses_only_a_failed_one(ray, tmp_path, capsys):
    from sb3_mbrl import compare

    conf_dir = tmp_path / "conf"
    conf_dir.mkdir()
    (conf_dir / "pcpmpc.yml").write_text(yaml.safe_dump({"Swimmer-v5": TINY_PCPMPC}))
    ppo = {"policy": "MlpPolicy", "n_timesteps": 200, "n_steps": 64, "batch_size": 64}
    (conf_dir / "ppo.yml").write_text(yaml.safe_dump({"Swimmer-v5": ppo}))
    (conf_dir / "bad.yml").write_text(yaml.safe_dump({"Swimmer-v5": {**TINY_PCPMPC, "n_candidates": 0}}))
    argv = ["--env", "Swimmer-v5", "--n-timesteps", "128", "--seeds", "1", "--eval-freq", "64", "--eval-episodes", "2"]
    argv += ["--env-kwargs", "max_episode_steps:30", "--out", str(tmp_path / "out"), "--conf-dir", str(conf_dir)]
    on_ray = [*argv, "-f", str(tmp_path / "ray"), "--jobs", "2"]
    with pytest.raises(SystemExit, match="bad seed 0"):
        compare.main([*on_ray, "--algos", "pcpmpc", "ppo", f"bad=pcpmpc:{conf_dir / 'bad.yml'}"])
    assert "| pcpmpc | 1 |" in (tmp_path / "out" / "compare.md").read_text()  # the finished runs are drawn
    bad = compare.run_dir(tmp_path / "ray", "bad", "Swimmer-v5", 0, algo="pcpmpc")
    assert "n_candidates" in (bad.parents[1] / "train.log").read_text() and not compare.finished(bad, "Swimmer-v5")
    # its own --out too: the runs kept in the first --out would be reused
    one = ["-f", str(tmp_path / "one"), "--out", str(tmp_path / "out_one"), "--jobs", "1"]
    compare.main([*argv, *one, "--algos", "pcpmpc", "ppo"])
    for algo in ("pcpmpc", "ppo"):  # the same runs either way
        one, on_ray_run = (
            np.load(compare.run_dir(tmp_path / folder, algo, "Swimmer-v5", 0) / "evaluations.npz")
            for folder in ("one", "ray")
        )
        assert all(np.array_equal(one[key], on_ray_run[key]) for key in one.files)
        config = yaml.unsafe_load(
            (compare.run_dir(tmp_path / "ray", algo, "Swimmer-v5", 0) / "Swimmer-v5" / "args.yml").read_text()
        )
        assert dict(config)["num_threads"] == 1  # --cpus-per-task
    capsys.readouterr()
    compare.main([*on_ray, "--algos", "pcpmpc", "ppo"])  # finished runs are reused: no task
    out = capsys.readouterr().out
    assert out.count("reusing") == 2 and "finished in" not in out


def test_horizon_sweep_cells_on_local_ray_are_those_of_one_job(ray, tmp_path):
    from sb3_mbrl.experiments import horizon_sweep

    argv = ["--env", "Swimmer-v5", "--horizons", "2", "3", "--seeds", "0", "1", "--episode-steps", "5"]
    argv += ["--n-candidates", "10", "--n-elites", "2", "--cem-iterations", "2"]
    on_ray = horizon_sweep.main([*argv, "--out", str(tmp_path / "ray"), "--jobs", "2"])
    one = horizon_sweep.main([*argv, "--out", str(tmp_path / "one"), "--jobs", "1", "--threads", "1"])
    key = lambda cell: (cell["horizon"], cell["seed"])  # noqa: E731
    assert len(on_ray) == 4
    assert [(key(cell), cell["return"]) for cell in sorted(on_ray, key=key)] == [
        (key(cell), cell["return"]) for cell in sorted(one, key=key)
    ]
    assert len((tmp_path / "ray" / "Swimmer-v5.csv").read_text().splitlines()) == 1 + 4  # written from the cells


def test_two_processes_optimize_one_optuna_study(tmp_path):
    import optuna

    storage = f"sqlite:///{tmp_path / 'study.db'}"
    conf = write_config(tmp_path, {"Swimmer-v5": TINY_PCPMPC})
    command = [sys.executable, "-m", "sb3_mbrl.train", "--algo", "pcpmpc", "--env", "Swimmer-v5", "-conf", conf]
    command += ["-optimize", "--n-trials", "2", "-n", "150", "--n-evaluations", "1", "--eval-episodes", "1"]
    command += ["--storage", storage, "--study-name", "shared", "--num-threads", "1", *SHORT_EPISODES]
    workers = [
        subprocess.Popen(
            [*command, "-f", f"logs{index}"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        for index in range(2)
    ]
    outputs = [worker.communicate(timeout=600)[0] for worker in workers]
    assert [worker.returncode for worker in workers] == [0, 0], outputs[0][-2000:] + outputs[1][-2000:]
    trials = optuna.load_study(study_name="shared", storage=storage).trials
    assert sorted(trial.number for trial in trials) == [0, 1, 2, 3]
    assert all(trial.state == optuna.trial.TrialState.COMPLETE for trial in trials)
    # each worker ran two of them, and sampled its own hyperparameters
    assert [output.count("finished with value") for output in outputs] == [2, 2]
    assert len({tuple(sorted(trial.params.items())) for trial in trials}) == 4


def test_workers_of_one_study_with_the_same_seed_are_warned():
    from sb3_mbrl.zoo import check_shared_study

    shared = ["--algo", "pcpmpc", "-optimize", "--storage", "sqlite:///study.db", "--study-name", "s"]
    with pytest.warns(UserWarning, match="needs its own --seed"):
        check_shared_study([*shared, "--seed", "3"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_shared_study(shared)  # a random seed per worker
        check_shared_study(["--algo", "pcpmpc", "-optimize", "--seed", "3"])  # one worker, its own study
