"""benchmarks.bench_mission: each real-time factor is the median of its runs, taken in rounds."""

from __future__ import annotations

import pytest

from benchmarks import bench_mission


def test_the_median_of_runs_takes_wall_and_cpu_each_on_its_own():
    runs = [{"agents": 2, "seconds": 60.0, "robot_s": 115, "wall_s": w, "cpu_s": c}
            for w, c in ((1.0, 3.0), (5.0, 1.0), (2.0, 2.0))]
    med = bench_mission.median_of(runs)
    assert (med["wall_s"], med["cpu_s"], med["runs"]) == (2.0, 2.0, 3)
    (wall_row, cpu_row) = bench_mission.rtf_rows(med)
    assert "median of 3" in wall_row["name"] and wall_row["value"] == 30.0 and cpu_row["value"] == 30.0


def test_repeated_rows_run_every_configuration_in_rounds(monkeypatch):
    order = []

    def fake_rtf(agents, seconds):
        order.append(agents)
        return {"agents": agents, "seconds": seconds, "robot_s": agents * seconds, "wall_s": 1.0, "cpu_s": 1.0}

    monkeypatch.setattr(bench_mission, "measure_rtf", fake_rtf)
    rows = bench_mission.run(seconds=10.0, agents=[1, 2], split_agents=0, procs=[], repeat=3)
    assert order == [1, 2, 1, 2, 1, 2]
    assert len(rows) == 4 and all("median of 3" in r["name"] for r in rows)
    with pytest.raises(ValueError, match="repeat must be >= 1"):
        bench_mission.run(seconds=10.0, agents=[1], split_agents=0, procs=[], repeat=0)
