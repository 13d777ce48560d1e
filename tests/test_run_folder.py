"""A training run's folder (tmskills.learn.run_folder): a run is replaced only by one that
succeeded, one ``train`` at a time writes it, and a full disk is one line naming the file."""

import errno
import hashlib
import importlib
import json
import os

import pytest
from synthetic_data import make_frame, save_dataset

from tmskills import cli
from tmskills.io import exclusive_folder
from tmskills.learn.run_folder import LOCK, RUN_FILES
from tmskills.learn.train import TrainConfig, train

TINY = [
    "--epochs",
    "1",
    "--filters",
    "8",
    "--decoder-hidden",
    "16",
    "--stride",
    "50",
    "--quiet",
    "--device",
    "cpu",
    "--friction-input",
]
FAST = TrainConfig(epochs=2, filters=8, decoder_hidden=16, stride=50, device="cpu", train_friction=None)


def _digests(folder):
    return {n: hashlib.sha256((folder / n).read_bytes()).hexdigest() for n in RUN_FILES}


@pytest.fixture
def old_run(tmp_path):
    """A run folder holding a (stand-in) calibrated run; the test checks not a byte changes."""
    run = tmp_path / "run"
    run.mkdir()
    for name in RUN_FILES:
        (run / name).write_bytes(f"the previous run's {name}".encode())
    return run, _digests(run)


def _frame():
    return make_frame(6, 150, splits=("train", "train", "val"))


def _nan_labels(path):
    frame = _frame()
    frame.loc[frame.index[7], "power_w"] = float("nan")
    save_dataset(frame, path)


def _corrupt_shard(path):
    save_dataset(_frame(), path)
    shard = path / "shards" / "shard_00000.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 4
    shard.write_bytes(bytes(data))


def _edited_manifest(path):
    save_dataset(_frame(), path)
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["config"]["frictions"] = [0.9]
    (path / "manifest.json").write_text(json.dumps(manifest))


def _huge_labels(path):
    frame = _frame()
    frame["power_w"] = frame["power_w"] * 1e30 + 1e30
    save_dataset(frame, path)


def _time_backwards(path):
    frame = _frame()
    t = frame["t_s"].to_numpy().copy()
    t[50], t[51] = t[51], t[50]
    frame["t_s"] = t
    save_dataset(frame, path)


BAD_DATA = {  # a dataset --data may name, and the words its refusal says
    "a mistyped folder": (lambda path: None, "not a tmskills dataset"),
    "a corrupt shard": (_corrupt_shard, "sha256 differs"),
    "NaN labels (hashes rewritten)": (_nan_labels, "NaN"),
    "1e30 W labels": (_huge_labels, "beyond the"),
    "time running backwards": (_time_backwards, "does not increase"),
    "an edited manifest config block": (_edited_manifest, "config_hash"),
}


@pytest.mark.parametrize("case", list(BAD_DATA))
def test_train_overwrite_on_bad_data_leaves_the_run_as_it_was(tmp_path, capsys, old_run, case):
    make, words = BAD_DATA[case]
    data = tmp_path / "data"
    make(data)
    run, before = old_run
    assert cli.main(["train", "--data", str(data), "--out", str(run), "--overwrite", *TINY]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert _digests(run) == before


def test_a_successful_overwrite_replaces_the_run_and_leaves_no_staging(tmp_path, capsys, old_run):
    data = save_dataset(_frame(), tmp_path / "data")
    run, before = old_run
    assert cli.main(["train", "--data", str(data), "--out", str(run), "--overwrite", *TINY]) == 0
    after = _digests(run)
    assert all(after[n] != before[n] for n in RUN_FILES)
    # The run ended cleanly: no lock file (holding a pid that is gone) is left behind.
    assert sorted(p.name for p in run.iterdir()) == sorted(RUN_FILES)


def test_a_second_train_into_a_folder_being_written_is_refused_at_once(tmp_path, capsys):
    data = save_dataset(_frame(), tmp_path / "data")
    run = tmp_path / "run"
    with exclusive_folder(run, LOCK, "tmskills train"):
        assert cli.main(["train", "--data", str(data), "--out", str(run), *TINY]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "being written by another tmskills train" in err
    assert not (run / "model.pt").exists()


@pytest.mark.parametrize("out", ["", "  "])
def test_an_empty_out_is_refused_not_read_as_the_default(tmp_path, capsys, monkeypatch, out):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["train", "--data", "d", "--out", out]) == 2
    assert "is empty" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def _diverging_at_epoch_2(monkeypatch):
    """Epoch 1 beats the untrained network (validation loss 5 -> 1), epoch 2's loss is NaN."""
    module = importlib.import_module("tmskills.learn.train")
    real, calls, losses = module.train_epoch, [], iter([5.0, 1.0, 1.0])

    def epoch(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs) if len(calls) == 1 else float("nan")

    monkeypatch.setattr(module, "train_epoch", epoch)
    monkeypatch.setattr(module, "_validate", lambda *args, **kwargs: (next(losses), 0.1))


def test_a_training_that_diverges_keeps_the_best_epoch_in_a_new_folder(tmp_path, monkeypatch):
    _diverging_at_epoch_2(monkeypatch)
    with pytest.raises(ValueError, match="diverged at epoch 2.*the best model so far is in"):
        train(_frame(), FAST, out_dir=tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "model.pt").exists()


def test_a_training_that_diverges_never_replaces_an_existing_run(monkeypatch, old_run):
    run, before = old_run
    _diverging_at_epoch_2(monkeypatch)
    with pytest.raises(ValueError, match="diverged at epoch 2.*was left as it was"):
        train(_frame(), FAST, out_dir=run, overwrite=True, progress=False)
    assert _digests(run) == before


def test_a_validation_loss_a_hundred_times_the_untrained_ones_is_divergence(tmp_path, monkeypatch):
    module = importlib.import_module("tmskills.learn.train")
    losses = iter([1.0, 500.0])  # untrained, then epoch 1
    monkeypatch.setattr(module, "_validate", lambda *args, **kwargs: (next(losses), 0.1))
    with pytest.raises(ValueError, match="diverged at epoch 1.*nothing was saved"):
        train(_frame(), FAST, out_dir=tmp_path / "run", progress=False)


def test_a_run_that_learned_nothing_says_so(tmp_path, capsys, monkeypatch):
    module = importlib.import_module("tmskills.learn.train")
    monkeypatch.setattr(module, "_validate", lambda *args, **kwargs: (2.0, 0.1))
    data = save_dataset(_frame(), tmp_path / "data")
    assert cli.main(["train", "--data", str(data), "--out", str(tmp_path / "run"), *TINY]) == 0
    err = capsys.readouterr().err
    assert "tmskills train: warning:" in err and "learned nothing" in err


def _full_disk(monkeypatch):
    """Every atomic write fails as on a full disk: the system names no file."""

    def fsync(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(importlib.import_module("tmskills.io").os, "fsync", fsync)


def _no_permission(monkeypatch):
    """Every write fails as in a folder made read-only mid-run: the system names the temporary."""

    def mkstemp(dir, prefix, suffix):
        raise PermissionError(errno.EACCES, "Permission denied", f"{dir}/{prefix}k3j9x2qa{suffix}")

    monkeypatch.setattr(importlib.import_module("tmskills.io").tempfile, "mkstemp", mkstemp)


@pytest.mark.parametrize(
    "command, target",
    [
        (["plan", "--surface", "planar", "--out", "{dir}/existing.csv"], "existing.csv"),
        (["rollout", "--surface", "planar", "--speed", "0.2", "--plot", "{dir}/wipe.png"], "wipe.png"),
        (["train", "--data", "{dir}/data", "--out", "{dir}/run", *TINY], "run/.train-staging/model.pt"),
        (
            [
                "collect",
                "--surfaces",
                "planar",
                "--skills-per-pattern",
                "1",
                "--patterns",
                "line",
                "--frictions",
                "0.4",
                "--workers",
                "1",
                "--out",
                "{dir}/collected",
            ],
            "collected/manifest.json",
        ),
    ],
)
@pytest.mark.parametrize(
    "fail, words",
    [(_full_disk, "No space left on device"), (_no_permission, "Permission denied")],
    ids=["full disk", "no permission"],
)
def test_a_failed_write_is_one_line_naming_the_file_and_destroys_nothing(
    tmp_path, capsys, monkeypatch, command, target, fail, words
):
    save_dataset(_frame(), tmp_path / "data")
    (tmp_path / "existing.csv").write_text("the user's file\n")
    fail(monkeypatch)
    assert cli.main([a.format(dir=tmp_path) for a in command]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and str(tmp_path / target) in err, err
    assert (tmp_path / "existing.csv").read_text() == "the user's file\n"
    assert not list(tmp_path.rglob(".*.tmp")) and not list(tmp_path.rglob(".train-staging"))


def test_a_writer_that_finished_leaves_no_lock_and_a_lock_it_removed_is_not_shared(tmp_path):
    folder = tmp_path / "run"
    with exclusive_folder(folder, LOCK, "tmskills train"):
        assert (folder / LOCK).read_text().strip() == str(os.getpid())
    assert not (folder / LOCK).exists()
    # A writer that opened the lock file before its holder removed it must not take the
    # folder: the new file (of a newer writer) is the lock now.
    with exclusive_folder(folder, LOCK, "tmskills train"):
        stale = open(folder / LOCK, "a+b", buffering=0)  # noqa: SIM115  must outlive the block: the lock is removed first
    try:
        import fcntl

        fcntl.flock(stale, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free: its holder is done
        from tmskills.io import _still_named

        assert not _still_named(stale, folder / LOCK)
    finally:
        stale.close()
