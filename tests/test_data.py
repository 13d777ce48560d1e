"""Power-label collection: resumable, deterministic across workers, honest about rejections."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tmskills.cli import main
from tmskills.data import COLUMNS, CollectConfig, collect, load_dataset, manifest_of
from tmskills.data.config import SurfacePlan, jobs_for, load_config


def small_config(out, **kw) -> CollectConfig:
    base = dict(
        out=str(out),
        workers=1,
        shard_size=2,
        patterns=("line", "zigzag"),
        frictions=(0.4,),
        surfaces={"planar": SurfacePlan(2, "train_val_test")},
    )
    base.update(kw)
    return CollectConfig(**base).validate()


def shard_bytes(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((path / "shards").glob("shard_*"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "ref"
    manifest = collect(small_config(out), progress=False)
    return out, manifest


def test_dataset_loads_with_the_documented_columns_and_units(reference):
    out, manifest = reference
    df = load_dataset(out)
    assert tuple(df.columns) == COLUMNS
    assert manifest["skills_kept"] == df["skill_id"].nunique() == 4
    for _, skill in df.groupby("skill_id"):
        dt = np.diff(skill["t_s"].to_numpy())
        np.testing.assert_allclose(dt, 0.01, atol=1e-9)  # 100 Hz rows, seconds
        drawn = skill["energy_drawn_j"].to_numpy()
        np.testing.assert_allclose(skill["power_w"].to_numpy(), drawn / 0.01, rtol=1e-9)
        tank = skill["tank_energy_j"].to_numpy()
        assert tank[0] - drawn[1:].sum() == pytest.approx(tank[-1], abs=1e-9)  # joules add up
        pressing = skill.loc[skill["contact"], "normal_force_n"]
        assert skill["f_d_n"].nunique() == 1
        f_d = skill["f_d_n"].iloc[0]
        assert 3.0 <= f_d <= 8.0  # drawn per skill
        assert abs(pressing.iloc[len(pressing) // 2 :].mean() - f_d) < 0.5  # newtons


def test_manifest_records_config_seeds_versions_and_scenes(reference):
    out, _ = reference
    m = manifest_of(out)
    assert m["schema_version"] == 1 and m["complete"]
    assert m["config"]["patterns"] == ["line", "zigzag"]
    assert m["seeds"] == [0, 1]
    assert set(m["versions"]) >= {"tmskills", "mujoco", "numpy", "pandas", "pyarrow"}
    assert set(m["scene_sha256"]) == {"planar-mu0.40"}
    assert len(m["shard_sha256"]) == m["n_shards"] == 2
    assert sum(m["splits"].values()) == 4


def test_same_config_same_bits_whatever_the_number_of_workers(reference, tmp_path):
    out, _ = reference
    collect(small_config(tmp_path / "two", workers=2), progress=False)
    assert shard_bytes(tmp_path / "two") == shard_bytes(out)


SMALL_TOML = (
    'shard_size = 2\npatterns = ["line", "zigzag"]\nfrictions = [0.4]\n'
    '[surfaces.planar]\nskills_per_pattern = 2\nsplit = "train_val_test"\n'
)


# The collection the interruption tests stop after its first shard: enough skills that the
# rest is still running when the signal arrives, on a loaded machine too.
INTERRUPTED_SKILLS_PER_PATTERN = 5


def interrupted_config(out) -> CollectConfig:
    return small_config(
        out, shard_size=1, surfaces={"planar": SurfacePlan(INTERRUPTED_SKILLS_PER_PATTERN, "train_val_test")}
    )


@pytest.fixture(scope="module")
def reference_1(tmp_path_factory):
    """The interrupted collection, uninterrupted: shards of one skill, 10 of them."""
    out = tmp_path_factory.mktemp("data") / "ref1"
    collect(interrupted_config(out), progress=False)
    return out


def _start_collect(tmp_path, *extra):
    """`tmskills collect` of reference_1's config in a subprocess (own session)."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        SMALL_TOML.replace("shard_size = 2", "shard_size = 1").replace(
            "skills_per_pattern = 2", f"skills_per_pattern = {INTERRUPTED_SKILLS_PER_PATTERN}"
        )
    )
    cmd = [
        sys.executable,
        "-m",
        "tmskills.cli",
        "collect",
        "--config",
        str(cfg),
        "--out",
        str(tmp_path / "out"),
        *extra,
    ]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_as_in_a_terminal,
    )
    return cmd, proc


def _as_in_a_terminal() -> None:
    """The child's SIGINT as a terminal's foreground job has it. A shell's background job
    (`make test &` in a script, as CI harnesses run it) starts with SIGINT ignored and every
    child inherits that, so no Ctrl-C could reach the collector (Python installs its
    KeyboardInterrupt handler only where SIGINT is not ignored at start-up)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_first_shard(out: Path, proc, seconds: float = 120) -> None:
    """Until a shard is written. Not shard_00000: the longest shards run first, so the first
    index can be the last written, a moment before the collection ends."""
    deadline = time.time() + seconds
    while not any((out / "shards").glob("shard_*.json")) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "--ppid", str(pid), "-o", "pid="], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")  # a zombie is dead, only not yet reaped


def test_killed_collection_stops_its_workers_and_resumes_to_the_same_result(reference_1, tmp_path, capsys):
    """SIGKILL the collector after its first shard: its workers die with it, silently, and
    --resume gives identical shards."""
    ref_out = reference_1
    cmd, proc = _start_collect(tmp_path, "--workers", "2")
    out = tmp_path / "out"
    _wait_for_first_shard(out, proc)
    assert proc.poll() is None, "the collection ended before it could be killed"
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=30)  # EOF: every holder of the pipe, the workers too, is gone
    deadline = time.time() + 5  # a process closes its files a moment before it is dead
    while any(_alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.01)
    assert len(workers) == 2 and not any(_alive(w) for w in workers)
    assert "Traceback" not in err and "Error" not in err
    assert any((out / "shards").glob("shard_*.json"))
    assert not manifest_of(out)["complete"]
    # A second start without --resume refuses to overwrite.
    args = cmd[cmd.index("collect") :]
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0
    assert shard_bytes(out) == shard_bytes(ref_out)
    assert manifest_of(out)["complete"]


def test_ctrl_c_is_one_line_exit_130_and_resume_continues(reference_1, tmp_path):
    ref_out = reference_1
    _, proc = _start_collect(tmp_path, "--workers", "2")
    out = tmp_path / "out"
    _wait_for_first_shard(out, proc)
    assert proc.poll() is None, "the collection ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # what the terminal sends: to the whole process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err.rstrip().splitlines()[-1] == "tmskills: interrupted"
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    collect(interrupted_config(out), resume=True, progress=False)
    assert shard_bytes(out) == shard_bytes(ref_out)


def test_a_rejected_skill_is_reported_with_its_reason(tmp_path):
    """A tank too small for the wipe runs dry: the skill is rejected, and the manifest says why."""
    m = collect(
        small_config(
            tmp_path / "dry", tank_energy_j=0.02, surfaces={"planar": SurfacePlan(1, "zeroshot")}, patterns=("line",)
        ),
        progress=False,
    )
    assert m["skills_kept"] == 0
    ((sid, reason),) = m["skills_rejected"].items()
    assert sid == "planar-mu0.40-line-00000" and "tank ran dry" in reason


def test_jobs_split_by_skill_not_by_time_step():
    cfg = CollectConfig(
        surfaces={"curved": SurfacePlan(20, "train_val_test"), "planar": SurfacePlan(2, "zeroshot")},
        frictions=(0.4, 0.3),
    ).validate()
    jobs = jobs_for(cfg)
    assert len(jobs) == 2 * 4 * 22 and len({j.skill_id for j in jobs}) == len(jobs)
    curved = [j for j in jobs if j.surface == "curved" and j.friction == 0.4]
    counts = {s: sum(j.split == s for j in curved) for s in ("train", "val", "test")}
    assert counts == {"train": 56, "val": 12, "test": 12}
    # The friction study repeats the same skills, with the same split.
    twin = {(j.surface, j.pattern, j.seed): j.split for j in jobs if j.friction == 0.4}
    assert all(twin[(j.surface, j.pattern, j.seed)] == j.split for j in jobs if j.friction == 0.3)


def test_bad_config_values_are_clear_errors(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('patterns = ["circle8"]\n[surfaces.planar]\nskills_per_pattern = 1\n')
    with pytest.raises(ValueError, match="unknown patterns"):
        load_config(cfg)
    with pytest.raises(ValueError, match="not found"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="not a tmskills dataset"):
        load_dataset(tmp_path)
