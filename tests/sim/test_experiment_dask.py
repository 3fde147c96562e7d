"""Sweeps run on a real Dask cluster: an embedded one by default, or one started elsewhere (here, by the test)."""

from __future__ import annotations

import json
import logging

from distributed import LocalCluster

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
