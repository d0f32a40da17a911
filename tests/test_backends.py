"""Sweeps on the process pool and on Ray give the same runs; workers die with their driver; bad run files rerun."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from gpc.app import experiments as ex
from gpc.app.backends import INSTALL_RAY, LocalBackend, RayBackend, make_backend, require_ray
from gpc.app.cli import main
from gpc.app.common import CLIError

ROOT = Path(__file__).resolve().parents[1]


def small_runs() -> list[ex.Run]:
    """Four short seeded runs: two learners, two seeds, with erroneous feedback (the oracle's RNG matters)."""
    return [ex.Run("robustness", "pendulum", learner, 0.2, 0.2, seed, 3)
            for learner in ("gpc", "coach") for seed in (0, 1)]


def without_timing(result: dict) -> str:
    """Everything but the wall time, as JSON text (so that NaN equals NaN, as in the stored files)."""
    return json.dumps({k: v for k, v in result.items() if k != "seconds"}, sort_keys=True)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="error",
             object_store_memory=100 * 1024 * 1024)
    yield ray
    ray.shutdown()


def test_each_run_is_identical_on_the_pool_and_on_ray(tmp_path: Path, local_ray) -> None:
    runs = small_runs()
    pool = ex.run_sweep(runs, tmp_path / "pool", 2, backend=LocalBackend(2))
    on_ray = ex.run_sweep(runs, tmp_path / "ray", 2, backend=RayBackend(2))
    assert set(pool) == set(on_ray) == {r.key for r in runs}
    for key in pool:
        assert without_timing(pool[key]) == without_timing(on_ray[key])
        stored = [json.loads((tmp_path / side / "runs" / f"{key}.json").read_text()) for side in ("pool", "ray")]
        assert without_timing(stored[0]) == without_timing(stored[1])
    assert local_ray.is_initialized()  # a Ray the caller started is left running


def test_a_sweep_on_ray_resumes_what_the_pool_stored(tmp_path: Path, local_ray) -> None:
    runs = small_runs()
    first = ex.run_sweep(runs[:2], tmp_path, 2)
    seen: list[dict | None] = []
    results = ex.run_sweep(runs, tmp_path, 2, progress=lambda done, total, r: seen.append(r),
                           backend=RayBackend(2))
    assert seen[0] is None and len(seen) == 1 + 2  # the first two were not run again
    assert all(without_timing(results[k]) == without_timing(first[k]) for k in first)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_reproduce_through_a_ray_head_and_address(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    ray_cli = Path(sys.executable).with_name("ray")
    port = free_port()
    temp = Path(tempfile.mkdtemp(prefix="gpc-ray-", dir="/tmp"))  # short: Ray's socket paths must fit 107 bytes
    head = subprocess.Popen(
        [str(ray_cli), "start", "--head", "--block", f"--port={port}", "--node-ip-address=127.0.0.1",
         "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats",
         f"--temp-dir={temp}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        args = ["reproduce", "learning-rate", "--seeds", "1", "--episodes", "2"]
        cluster = tmp_path / "cluster"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the head takes a few seconds to come up
            assert head.poll() is None, "ray start --head exited"
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.5)
        code = subprocess.run([sys.executable, "-m", "gpc", *args, "--backend", "ray", "--address",
                               f"127.0.0.1:{port}", "--out", str(cluster)], capture_output=True, text=True,
                              cwd=tmp_path, timeout=180)
        assert code.returncode == 0, code.stderr[-2000:]
        assert f"the Ray cluster at 127.0.0.1:{port}" in code.stderr
        assert main([*args, "--out", str(tmp_path / "pool")]) == 0
        pool = ex.load_results(tmp_path / "pool")
        remote = ex.load_results(cluster)
        assert len(pool) == len(ex.plan_presets("learning-rate", 1, 2)) and set(pool) == set(remote)
        assert all(without_timing(pool[k]) == without_timing(remote[k]) for k in pool)
    finally:
        os.killpg(head.pid, signal.SIGTERM)  # `ray start --block` stops the processes it started
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
        shutil.rmtree(temp, ignore_errors=True)


def test_without_ray_the_ray_backend_is_one_line_and_exit_2(monkeypatch, capsys, tmp_path: Path) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if it were not installed
    with pytest.raises(CLIError, match="pip install"):
        require_ray()
    assert main(["reproduce", "learning-rate", "--seeds", "1", "--backend", "ray", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"gpc: error: {INSTALL_RAY}"]
    assert not (tmp_path / "runs").exists()  # nothing ran
    with pytest.raises(CLIError, match="--address needs --backend ray"):
        make_backend("local", 2, "auto")


def test_a_malformed_run_file_is_run_again(tmp_path: Path) -> None:
    bad = ("{}", "[]", '{"key": 1}', "not json", '{"run": {}, "key": "another", "eval_return": 0, '
           '"eval_returns": [], "episodes": [], "rate_range": []}')
    runs = [ex.Run("robustness", "cartpole", "gpc", 0.0, 0.2, seed, 1) for seed in range(len(bad))]
    store = tmp_path / "runs"
    store.mkdir()
    for run, text in zip(runs, bad, strict=True):
        (store / f"{run.key}.json").write_text(text)
    assert ex.load_results(tmp_path) == {}
    seen: list[dict | None] = []
    results = ex.run_sweep(runs, tmp_path, 2, progress=lambda done, total, r: seen.append(r))
    assert seen[0] is None and len(seen) == 1 + len(runs)  # every one ran again
    assert all(results[run.key]["key"] == run.key for run in runs)
    assert {k: without_timing(v) for k, v in ex.load_results(tmp_path).items()} == {
        k: without_timing(v) for k, v in results.items()}


def descendants(pid: int) -> set[int]:
    """The processes below ``pid`` (from /proc), without the multiprocessing resource tracker."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if b"resource_tracker" not in cmdline:
            parents[int(stat.parent.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process tree from /proc")
def test_workers_exit_when_the_driver_is_killed(tmp_path: Path) -> None:
    driver = subprocess.Popen([sys.executable, "-m", "gpc", "reproduce", "learning-rate", "--seeds", "1",
                               "--episodes", "400", "--jobs", "2", "--out", str(tmp_path)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    deadline = time.monotonic() + 60
    workers: set[int] = set()
    while time.monotonic() < deadline and len(workers) < 2:
        time.sleep(0.2)
        workers = descendants(driver.pid)
    assert len(workers) >= 2, "the pool's workers did not start"
    time.sleep(1.0)  # they are teaching now
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(alive(p) for p in workers):
        time.sleep(0.2)
    left = [p for p in workers if alive(p)]
    assert not left, f"workers still running after their driver was killed: {left}"
