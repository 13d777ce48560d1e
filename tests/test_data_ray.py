"""The Ray backend (`collect --backend ray`): the same dataset as the local pool, byte for byte,
after a killed driver and after a worker that died mid-shard. One local Ray instance for the
module (2 CPUs); the command-line runs join it with --address."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason='the Ray extra: pip install -e ".[ray]"')

from test_data import SMALL_TOML, shard_bytes, small_config  # noqa: E402

from tmskills.data import collect, manifest_of  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance; yields its address for `--address`."""
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def local_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ray") / "local"
    return out, collect(small_config(out), progress=False)


def _comparable(manifest: dict) -> dict:
    """A manifest without what says where it ran."""
    m = {
        k: v
        for k, v in manifest.items()
        if k not in ("wall_seconds", "start_seconds", "skills_per_s", "workers", "skills_run", "recollected")
    }
    m["config"] = {k: v for k, v in m["config"].items() if k not in ("out", "backend", "workers")}
    return m


def test_ray_backend_writes_the_same_dataset_as_the_local_pool(cluster, local_reference, tmp_path):
    ref, ref_manifest = local_reference
    manifest = collect(small_config(tmp_path / "ray", backend="ray", workers=0), progress=False)
    assert shard_bytes(tmp_path / "ray") == shard_bytes(ref)
    assert _comparable(manifest_of(tmp_path / "ray")) == _comparable(manifest_of(ref))
    assert manifest["workers"] == "ray: 2 CPUs on 1 node"


def _cli(cluster, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(SMALL_TOML)
    return [
        sys.executable,
        "-m",
        "tmskills.cli",
        "collect",
        "--config",
        str(cfg),
        "--out",
        str(tmp_path / "out"),
        "--backend",
        "ray",
        "--address",
        cluster,
    ]


def test_a_killed_ray_driver_resumes_to_the_same_result(cluster, tmp_path):
    """SIGKILL the driver after its first shard; the cluster lives on; --resume completes it.

    Shards of one skill: after the first of four, three remain, so the kill lands mid-job
    even when a loaded machine lets the driver write several shards between two polls."""
    ref = tmp_path / "ref"
    collect(small_config(ref, shard_size=1), progress=False)
    proc = subprocess.Popen(
        _cli(cluster, tmp_path) + ["--workers", "1", "--shard-size", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    first = tmp_path / "out" / "shards" / "shard_00000.json"
    deadline = time.time() + 120
    while not first.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.exists() and not manifest_of(tmp_path / "out")["complete"]
    manifest = collect(small_config(tmp_path / "out", backend="ray", shard_size=1), resume=True, progress=False)
    assert 0 <= manifest["skills_run"] <= 3  # what the killed driver had not written (0: all, bar the manifest)
    assert shard_bytes(tmp_path / "out") == shard_bytes(ref)
    assert manifest_of(tmp_path / "out")["complete"]


def test_a_worker_killed_mid_shard_is_retried_and_its_shard_written_once(cluster, local_reference, tmp_path):
    """Kill the Ray worker process running a shard: Ray runs the task again, the driver writes
    the shard once, and the dataset is the local pool's."""
    ref, _ = local_reference
    killed = []

    def kill_one_worker():
        deadline = time.time() + 60
        while not killed and time.time() < deadline:
            ps = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True).stdout
            for line in ps.splitlines():
                pid, _, title = line.strip().partition(" ")
                if title.strip() == "ray::collect_shard":
                    os.kill(int(pid), signal.SIGKILL)
                    killed.append(int(pid))
                    return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    out = tmp_path / "retried"
    collect(small_config(out, backend="ray"), progress=False)
    killer.join()
    assert killed, "no worker was seen running a shard"
    assert shard_bytes(out) == shard_bytes(ref)
    assert sorted(p.name for p in (out / "shards").iterdir()) == sorted(shard_bytes(ref))


def test_heat_map_planned_by_ray_tasks_is_the_serial_one(cluster):
    from test_data_backends import heat_map

    from tmskills.data.backends import RayBackend

    serial, on_ray = heat_map(), heat_map(RayBackend())
    for name in ("line", "random"):
        np.testing.assert_array_equal(on_ray.energy_j[name], serial.energy_j[name])
