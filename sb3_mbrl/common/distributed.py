"""
Independent tasks (``compare``'s trainings, sweep and model-study cells) one after another in this process
(``--jobs 1``) or as Ray tasks (``--jobs N``: a local Ray by default, ``--ray-address`` for an existing cluster).

Each Ray task declares ``--cpus-per-task`` CPUs (and ``--gpus-per-task`` GPUs) and runs with as many torch threads,
at most ``--jobs`` tasks are in flight, and a task that fails or whose worker dies is reported and loses only
itself: the callers write a result only when its task has ended, so a rerun runs exactly the missing tasks again.
"""

import argparse
import ctypes
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from tqdm.auto import tqdm

Task = TypeVar("Task")

RAY_INSTALL = 'pip install -e ".[distributed]" (Ray; or pip install "ray>=2.9")'


@dataclass(frozen=True)
class Resources:
    """How tasks run: ``jobs`` at a time, on ``ray_address`` (None: this process for one job, else a local Ray)."""

    jobs: int = 1
    ray_address: str | None = None
    cpus_per_task: int = 1
    gpus_per_task: float = 0.0

    @property
    def uses_ray(self) -> bool:
        return self.jobs > 1 or self.ray_address is not None


class TasksFailed(RuntimeError):
    """Some tasks failed (the others' results were all yielded first): ``tasks`` are they, ``failures`` their
    (description, error)."""

    def __init__(self, tasks: list, failures: list[tuple[str, str]]):
        self.tasks, self.failures = tasks, failures
        lines = [f"{description}: {(error.strip().splitlines() or [''])[-1]}" for description, error in failures]
        super().__init__(f"{len(failures)} task(s) failed (rerun to run them again):\n  " + "\n  ".join(lines))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--jobs``, ``--ray-address``, ``--cpus-per-task``, ``--gpus-per-task``."""
    group = parser.add_argument_group("parallel tasks (Ray)")
    group.add_argument(
        "--jobs",
        type=int,
        default=1,
        help=f"tasks at a time: 1 runs them in this process, N > 1 on Ray ({RAY_INSTALL})",
    )
    group.add_argument(
        "--ray-address",
        default=None,
        help="an existing Ray cluster (e.g. 10.0.0.1:6379 or auto); default: a local Ray of jobs x cpus-per-task CPUs",
    )
    group.add_argument("--cpus-per-task", type=int, default=1, help="CPUs each task declares (and its torch threads)")
    group.add_argument("--gpus-per-task", type=float, default=0.0, help="GPUs each task declares (Ray only)")


def resources_from(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Resources:
    """The parsed ``add_arguments`` options, checked (a clear ``parser.error`` naming the option)."""
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.cpus_per_task < 1:
        parser.error(f"--cpus-per-task must be >= 1, got {args.cpus_per_task}")
    if args.gpus_per_task < 0:
        parser.error(f"--gpus-per-task must be >= 0, got {args.gpus_per_task}")
    resources = Resources(args.jobs, args.ray_address, args.cpus_per_task, args.gpus_per_task)
    if resources.gpus_per_task > 0 and not resources.uses_ray:
        parser.error("--gpus-per-task needs Ray: give --jobs N > 1 or --ray-address")
    if resources.uses_ray and not ray_installed():
        option = f"--jobs {args.jobs}" if args.jobs > 1 else "--ray-address"
        parser.error(f"{option} runs tasks on Ray, which is not installed: {RAY_INSTALL}; or give --jobs 1")
    return resources


def ray_installed() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def die_with_parent() -> None:
    """``preexec_fn`` of a subprocess: killed when the process that started it dies (Linux; elsewhere a no-op), so
    that a killed Ray worker leaves no training behind."""
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)


def _timed(function: Callable, task: Any, torch_threads: int | None, /, **shared: Any) -> tuple[bool, Any, float]:
    """Run ``function(task, **shared)`` (with ``torch_threads`` unless None): (True, result, seconds), or (False,
    traceback text, seconds)."""
    if torch_threads is not None:
        import torch as th

        th.set_num_threads(torch_threads)
    start = time.perf_counter()
    try:
        return True, function(task, **shared), time.perf_counter() - start
    except Exception:  # the task fails, not the others: reported by run_tasks
        return False, traceback.format_exc(), time.perf_counter() - start


def _init_ray(resources: Resources):
    import ray

    if not ray.is_initialized():
        if resources.ray_address is not None:
            ray.init(address=resources.ray_address)
        else:  # N tasks of C CPUs at a time on this machine
            ray.init(num_cpus=resources.jobs * resources.cpus_per_task, include_dashboard=False)
    available = ray.cluster_resources()
    for name, needed in (("CPU", resources.cpus_per_task), ("GPU", resources.gpus_per_task)):
        if needed > available.get(name, 0):
            raise SystemExit(
                f"every task asks for {needed:g} {name}(s) (--{name.lower()}s-per-task) but the Ray cluster has "
                f"{available.get(name, 0):g}"
            )
    return ray


def run_tasks(
    function: Callable[..., Any],
    tasks: Sequence[Task],
    resources: Resources,
    describe: Callable[[Task], str] = str,
    shared: dict[str, Any] | None = None,
    desc: str = "tasks",
) -> Iterator[tuple[Task, Any]]:
    """
    ``(task, function(task, **shared))`` for every task, in the order they finish; one line per finished task with
    its wall-clock, and a progress bar over the tasks. ``function`` must be importable (a module-level function) to
    run on Ray; ``shared`` values are sent to the cluster once. After the last result, raises ``TasksFailed`` if any
    task failed.
    """
    shared = dict(shared or {})
    failed: list[Task] = []
    failures: list[tuple[str, str]] = []
    with tqdm(total=len(tasks), desc=desc, mininterval=5) as bar:

        def finish(task: Task, succeeded: bool, value: Any, seconds: float) -> bool:
            bar.update(1)
            done = f"[{bar.n}/{len(tasks)}] {describe(task)}"
            if succeeded:
                tqdm.write(f"{done}: finished in {seconds / 60:.1f} min")
            else:
                failed.append(task)
                failures.append((describe(task), value))
                tqdm.write(f"{done}: FAILED after {seconds / 60:.1f} min\n{value}")
            return succeeded

        if not resources.uses_ray:
            for task in tasks:
                succeeded, value, seconds = _timed(function, task, None, **shared)
                if finish(task, succeeded, value, seconds):
                    yield task, value
        elif tasks:
            ray = _init_ray(resources)
            remote = ray.remote(_timed).options(
                num_cpus=resources.cpus_per_task, num_gpus=resources.gpus_per_task, max_retries=0
            )
            shared_refs = {key: ray.put(value) for key, value in shared.items()}  # sent once, not per task
            waiting, in_flight, started = list(tasks), {}, {}
            while waiting or in_flight:
                while waiting and len(in_flight) < resources.jobs:
                    task = waiting.pop(0)
                    reference = remote.remote(function, task, resources.cpus_per_task, **shared_refs)
                    in_flight[reference], started[reference] = task, time.perf_counter()
                (reference,), _ = ray.wait(list(in_flight), num_returns=1)
                task = in_flight.pop(reference)
                try:
                    succeeded, value, seconds = ray.get(reference)
                except Exception as error:  # the worker died (killed, out of memory) or the cluster went away
                    succeeded, value = False, f"{type(error).__name__}: {error}"
                    seconds = time.perf_counter() - started[reference]
                if finish(task, succeeded, value, seconds):
                    yield task, value
    if failures:
        raise TasksFailed(failed, failures)
