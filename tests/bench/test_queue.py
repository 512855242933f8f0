"""``servoplan bench queue`` end to end on a throw-away Redis + PostgreSQL (``tests/support/localservers.py``),
one mission per configuration. Run in this process (not as a subprocess), so the workers it starts are always
stopped by its own ``with``."""

from __future__ import annotations

import argparse
import json

import pytest

from tests.service.conftest import require_scaleout_servers


def test_bench_queue_runs_the_three_configurations_and_writes_its_outputs(tmp_path, capsys):
    require_scaleout_servers()
    from servoplan.bench import queue as bench_queue
    from tests.support.localservers import PostgresServer, RedisServer

    redis, pg = RedisServer(tmp_path / "redis"), PostgresServer()
    try:
        redis.start()
        pg.start()
        args = argparse.Namespace(missions=1, workers="1,2", planning_time=1.0, quick=False, out=str(tmp_path),
                                  queue_url=redis.url, database_url=pg.create_database("bench_queue"))
        assert bench_queue.run(args) == 0
    finally:
        pg.remove()
        redis.stop()
    summary = json.loads(capsys.readouterr().out)
    assert summary["all_done"] and summary["missions"] == 1
    assert set(summary["queue_per_min"]) == {"1", "2"} and summary["local_per_min"] > 0
    assert summary["ratio_2_vs_1_workers"] > 0 and len(summary["load"]) == 3
    for name in ("queue_throughput.csv", "queue_throughput.png", "queue_throughput.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert "queue, 2 workers" in (tmp_path / "queue_throughput.md").read_text()


def test_bench_queue_refuses_bad_worker_counts(tmp_path):
    from servoplan.bench import queue as bench_queue
    from servoplan.contract.errors import InvalidRequest

    for workers in ("0,1", "x", "1,9"):
        args = argparse.Namespace(missions=1, workers=workers, planning_time=1.0, quick=False, out=str(tmp_path),
                                  queue_url="redis://127.0.0.1:1/0", database_url="sqlite://")
        with pytest.raises(InvalidRequest) as err:
            bench_queue.run(args)
        assert err.value.field == "workers"


def test_bench_queue_names_the_missing_queue_or_store(tmp_path):
    from servoplan.bench import queue as bench_queue
    from servoplan.contract.errors import InvalidRequest

    for urls, field in (({"queue_url": None, "database_url": "sqlite://"}, "queue_url"),
                        ({"queue_url": "http://x", "database_url": "sqlite://"}, "queue_url"),
                        ({"queue_url": "redis://127.0.0.1:1/0", "database_url": None}, "database_url")):
        args = argparse.Namespace(missions=1, workers="1", planning_time=1.0, quick=False, out=str(tmp_path), **urls)
        with pytest.raises(InvalidRequest) as err:
            bench_queue.run(args)
        assert err.value.field == field
