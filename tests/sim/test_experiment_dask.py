"""Sweeps run on a real Dask cluster: an embedded one by default, or one started elsewhere (here, by the test)."""

from __future__ import annotations

import json
import logging

from distributed import LocalCluster
from distributed.diagnostics.plugin import SchedulerPlugin

from tools.cli import main

SWEEP = ["experiment", "--agents", "1", "--arenas", "arena3", "--seeds", "2", "--minutes", "0.15", "--jobs", "2",
         "--cover-minutes", "0", "--no-progress"]


def test_a_sweep_on_an_existing_scheduler_gives_the_table_of_the_embedded_cluster(tmp_path, capsys):
    assert main([*SWEEP, "--out", str(tmp_path / "local")]) == 0
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      worker_dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert main([*SWEEP, "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "remote")]) == 0
        assert "one_run" in cluster.scheduler.task_prefixes, "the missions ran on the test's cluster"
    local, remote = (json.loads((tmp_path / d / "table.json").read_text()) for d in ("local", "remote"))
    assert local == remote and local[0]["runs"] == 2
    runs = json.loads((tmp_path / "remote" / "runs.json").read_text())
    assert sorted(m["seed"] for m in runs) == [0, 1]


def test_a_scheduler_address_without_a_scheme_is_a_usage_error(tmp_path, capsys):
    assert main([*SWEEP, "--scheduler", "localhost:8786", "--out", str(tmp_path / "x")]) == 2
    assert "expected tcp://HOST:PORT" in capsys.readouterr().err


class _StartOrder(SchedulerPlugin):
    """A scheduler plugin that notes each task's user priority in the order tasks are sent to a worker."""

    name = "start-order"

    def __init__(self, scheduler) -> None:  # noqa: ANN001
        self.scheduler = scheduler
        self.started: list[int] = []

    def transition(self, key, start, finish, *args, **kwargs) -> None:  # noqa: ANN001
        if finish == "processing" and "one_run" in str(key):
            self.started.append(-self.scheduler.tasks[key].priority[0])


def test_a_sweep_starts_its_longest_runs_first(tmp_path, capsys):
    # Jobs are listed one robot first; on one worker the two-robot runs must still start first.
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      worker_dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        order = _StartOrder(cluster.scheduler)
        cluster.scheduler.add_plugin(order)
        args = ["experiment", "--agents", "1,2", "--arenas", "arena3", "--seeds", "2", "--minutes", "0.1",
                "--cover-minutes", "0", "--no-progress", "--scheduler", cluster.scheduler_address,
                "--out", str(tmp_path / "lpt")]
        assert main(args) == 0
    assert order.started == [12, 12, 6, 6], "2 robots x 6 s before 1 robot x 6 s"
