"""Where the studies' tasks run: joblib's backends, with a progress bar on stderr.

A task is a pure function of its arguments (runtime/studies/step_tasks.py: robot, method,
run-time parameters, step test), so its result does not depend on where it ran. An ``Executor``
hands the tasks to joblib: in this process (``jobs=1``), in ``jobs`` local processes (joblib's
loky backend, whose workers are reused from one call to the next), or, given a
dask.distributed scheduler address, to that cluster's workers (joblib's dask backend). No
scheduling of linmpc's own. The dask workers must see the same files as this process (the
robot files and the generated folders: a shared file system, or the same checkout on every
host).
"""
from __future__ import annotations

import importlib
from contextlib import contextmanager
from typing import Callable, Iterable

import click

from .cli_types import ProgressBar

# What tuning and the parallel studies need beyond linmpc's own dependencies: the 'tune' extra.
TUNE_EXTRA = ("optuna", "joblib", "distributed", "tqdm")


def executor_options(command):
    """--jobs and --dask, what every command that runs tasks takes (``Executor(jobs, dask)``)."""
    command = click.option("--dask", "dask_address", default=None, metavar="ADDRESS",
                           help="Run the step tests on this dask.distributed scheduler "
                                "(tcp://host:8786) instead, through joblib's dask backend.")(command)
    return click.option("--jobs", type=int, default=1, show_default=True,
                        help="Local processes running the step tests (-1: every core).")(command)


class ParallelError(click.ClickException):
    """A backend that cannot run: a module of the 'tune' extra missing, a scheduler out of reach
    (one line; the command line exits with status 1)."""


def require_tune_extra(*modules: str) -> None:
    """Imports the extra's modules (default: all), or one line saying how to install them."""
    for name in modules or TUNE_EXTRA:
        try:
            importlib.import_module(name)
        except ImportError:
            raise ParallelError(f"{name} is not installed: tuning and the parallel studies need "
                                    "linmpc's 'tune' extra (pip install -e '.[tune]'; make install "
                                    "installs it)") from None


class Executor:
    """Runs batches of tasks on one backend; a dask client is opened once and closed at exit."""

    def __init__(self, jobs: int = 1, dask_address: str | None = None):
        require_tune_extra("joblib", "tqdm", *(("distributed",) if dask_address is not None else ()))
        if jobs == 0 or jobs < -1:
            raise click.BadParameter(f"{jobs} is neither a number of processes nor -1 (every core)",
                                     param_hint="'--jobs'")
        self.jobs, self.dask_address = jobs, dask_address
        self.client = None
        self._local_workers = False       # whether joblib started loky workers for this executor

    def __enter__(self) -> "Executor":
        if self.dask_address is not None:
            from dask.distributed import Client
            try:
                self.client = Client(self.dask_address, timeout="20s")
            except OSError as err:
                raise ParallelError(f"could not reach the dask scheduler at {self.dask_address}: {err}") from None
        return self

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._local_workers:
            # loky keeps its workers for 300 s for the next call; a process that exits waits for
            # its children, so one that ends after its executor (a demo section) would wait that long
            from joblib.externals.loky import get_reusable_executor
            get_reusable_executor(max_workers=self.width).shutdown(wait=True)
            self._local_workers = False

    @property
    def width(self) -> int:
        """How many tasks run at once: the cluster's worker threads, or the local processes."""
        import joblib
        if self.client is not None:
            return max(1, sum(self.client.nthreads().values()))
        return joblib.cpu_count() if self.jobs == -1 else self.jobs

    @property
    def where(self) -> str:
        if self.client is not None:
            return f"dask cluster {self.dask_address} ({self.width} worker threads)"
        return "this process" if self.jobs == 1 else f"{self.width} local processes"

    @contextmanager
    def _backend(self):
        import joblib
        if self.client is not None:
            with joblib.parallel_config(backend="dask", n_jobs=-1):
                yield
        else:
            self._local_workers = self.jobs != 1
            with joblib.parallel_config(backend="loky", n_jobs=self.jobs):
                yield

    def map(self, function: Callable, tasks: Iterable, bar: str | None = None) -> list:
        """[function(task) for task in tasks], in order, run on the backend; with ``bar``, its
        progress of that name on stderr (a bar on a terminal, a line per task in a log)."""
        import joblib
        tasks = list(tasks)
        results = []
        with self._backend(), ProgressBar(len(tasks), bar or "", "task", enabled=bar is not None,
                                          leave=False) as progress_bar:
            for result in joblib.Parallel(return_as="generator")(joblib.delayed(function)(t) for t in tasks):
                results.append(result)
                progress_bar.update()
        return results

