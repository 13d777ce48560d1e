"""`tmskills finetune`: a new run folder adapted from a model on a few of a dataset's train
skills (a robot record's), and every bad input one line; `tmskills train --init-from`."""

import json

import pandas as pd
import pytest
import torch
from synthetic_record import make_record_frame, record_ids, save_record, train_tiny_model

from tmskills.cli import main
from tmskills.learn import EnergyEstimator
from tmskills.learn import evaluate as ev
from tmskills.learn.checkpoint import load_checkpoint, weights_digest

torch.set_num_threads(2)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return train_tiny_model(tmp_path_factory.mktemp("base"))


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    """Another plant: the same kind of skills drawing 1.5x the energy; 6 train, 3 test, 3 val runs."""
    frame = make_record_frame()
    return frame, save_record(frame, tmp_path_factory.mktemp("rec") / "rec")


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_finetune_writes_a_run_of_trains_layout_with_its_provenance(base, record, tmp_path, capsys):
    frame, data = record
    before = (base / "model.pt").read_bytes()
    out = tmp_path / "ft"
    assert (
        main(
            [
                *("finetune", "--model", str(base), "--data", str(data), "--skills", "4", "--out", str(out)),
                *("--epochs", "2", "--adapt", "decoder"),
            ]
        )
        == 0
    )
    assert "on 4 of 6 'train' skills" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["history.csv", "loss.png", "model.pt"]
    assert (base / "model.pt").read_bytes() == before  # the base is never touched
    history = pd.read_csv(out / "history.csv")
    assert list(history["epoch"]) == [1, 2] and history["val_loss"].notna().all()
    ckpt = load_checkpoint(out / "model.pt")
    base_ckpt = load_checkpoint(base / "model.pt")
    tuned = ckpt["finetune"]
    assert tuned["k"] == 4 and tuned["available"] == 6 and tuned["adapt"] == "decoder"
    assert len(tuned["skills"]) == 4 and set(tuned["skills"]) <= set(record_ids(frame, "train"))
    assert tuned["base_weights_sha256"] == weights_digest(base_ckpt["state_dict"])
    assert ckpt["train_config"] == base_ckpt["train_config"] and ckpt["scaler"] == base_ckpt["scaler"]
    for name, weights in ckpt["state_dict"].items():  # the encoder as it was, the decoder moved
        same = torch.equal(weights, base_ckpt["state_dict"][name])
        assert same == name.startswith("encoder."), name
    # The new run is a model like any other: evaluate scores it on the record's test runs.
    assert EnergyEstimator.load(out / "model.pt").info["finetune"]["skills"] == tuned["skills"]
    assert main(["evaluate", "--model", str(out), "--data", str(data), "--no-plots", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["robot-test"]["n_skills"] == 3


def test_finetuning_on_the_records_train_runs_lowers_the_error_on_its_test_runs(base, record, tmp_path):
    """The record's plant draws 1.5x: the base model is ~40 % off on the test runs' energy;
    fitted on the six train runs, much less."""
    frame, data = record
    assert (
        main(
            [
                "finetune",
                "--model",
                str(base),
                "--data",
                str(data),
                "--out",
                str(tmp_path / "ft"),
                "--lr",
                "1e-2",
                "--adapt",
                "decoder",
                "--quiet",
            ]
        )
        == 0
    )
    test = frame[frame["split"] == "test"]
    before = ev.per_skill(EnergyEstimator.load(base / "model.pt"), test)["mape_sum"].mean()
    after = ev.per_skill(EnergyEstimator.load(tmp_path / "ft" / "model.pt"), test)["mape_sum"].mean()
    assert before > 30.0 and after < 0.5 * before, (before, after)


def test_the_same_finetune_twice_writes_the_same_bytes_and_the_seed_draws_the_skills(base, record, tmp_path):
    _, data = record
    args = ["finetune", "--model", str(base), "--data", str(data), "--skills", "3", "--quiet", "--adapt", "decoder"]
    for name, seed in (("a", "0"), ("b", "0"), ("c", "5")):
        assert main([*args, "--seed", seed, "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / "a" / "model.pt").read_bytes() == (tmp_path / "b" / "model.pt").read_bytes()
    skills = {n: load_checkpoint(tmp_path / n / "model.pt")["finetune"]["skills"] for n in "ac"}
    assert skills["a"] != skills["c"]


def test_adapt_all_moves_every_weight(base, record, tmp_path):
    _, data = record
    assert (
        main(
            [
                "finetune",
                "--model",
                str(base),
                "--data",
                str(data),
                "--adapt",
                "all",
                "--quiet",
                "--epochs",
                "1",
                "--out",
                str(tmp_path / "ft"),
            ]
        )
        == 0
    )
    tuned, old = (load_checkpoint(p / "model.pt")["state_dict"] for p in (tmp_path / "ft", base))
    assert not any(torch.equal(v, old[k]) for k, v in tuned.items() if k.endswith("weight"))


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--skills", "7"], "--skills 7: --data {data} has only 6 'train' skills; ask for at most 6"),
        (["--skills", "0"], "--skills must be"),
        (["--epochs", "0"], "--epochs must be"),
        (["--lr", "0"], "lr must be"),
    ],
)
def test_bad_finetune_input_is_one_line_and_writes_nothing(base, record, tmp_path, capsys, extra, words):
    _, data = record
    out = tmp_path / "ft"
    assert main(["finetune", "--model", str(base), "--data", str(data), "--out", str(out), *extra]) == 2
    assert words.format(data=data) in _one_line(capsys)
    assert not out.exists() or not any(out.iterdir())


def test_a_record_without_train_runs_and_the_models_own_folder_are_refused(base, tmp_path, capsys):
    data = save_record(make_record_frame(4, splits=("test", "val")), tmp_path / "rec")
    assert main(["finetune", "--model", str(base), "--data", str(data), "--out", str(tmp_path / "ft")]) == 2
    assert "has no 'train' skills to fine-tune on (it holds 2 test, 2 val)" in _one_line(capsys)
    before = (base / "model.pt").read_bytes()
    assert main(["finetune", "--model", str(base), "--data", str(data), "--out", str(base), "--overwrite"]) == 2
    assert "is the folder of the model being fine-tuned" in _one_line(capsys)
    assert (base / "model.pt").read_bytes() == before
    occupied = tmp_path / "occupied"
    occupied.mkdir()
    (occupied / "model.pt").write_bytes(before)
    assert main(["finetune", "--model", str(base), "--data", str(data), "--out", str(occupied)]) == 2
    assert "already holds a training run" in _one_line(capsys)


def test_an_older_record_without_plan_identity_loads_and_fine_tunes(base, tmp_path, capsys):
    """A record written before runs kept their plan (pattern, seed, f_d, ...) is data all the same."""
    data = save_record(make_record_frame(6, splits=("train", "test")), tmp_path / "old", plan_identity=False)
    assert "plan" not in json.loads((data / "manifest.json").read_text())["runs"][0]
    assert (
        main(
            [
                "finetune",
                "--model",
                str(base),
                "--data",
                str(data),
                "--out",
                str(tmp_path / "ft"),
                "--quiet",
                "--epochs",
                "1",
            ]
        )
        == 0
    )


# --------------------------------------------------------------------------- train --init-from


def test_train_init_from_starts_at_the_models_weights_and_keeps_its_scaler(base, record, tmp_path, capsys):
    """At a learning rate of 1e-12 one epoch leaves the weights where they started: the base's,
    not a random draw; the scaler is the base's (not the record's statistics); the provenance
    names the start."""
    _, data = record
    out = tmp_path / "init"
    assert (
        main(
            [
                "train",
                "--data",
                str(data),
                "--out",
                str(out),
                "--init-from",
                str(base),
                "--quiet",
                "--epochs",
                "1",
                "--lr",
                "1e-12",
                "--filters",
                "16",
                "--decoder-hidden",
                "16",
                "--device",
                "cpu",
                "--batch-size",
                "32",
                "--lr-schedule",
                "constant",
            ]
        )
        == 0
    )
    ckpt, start = load_checkpoint(out / "model.pt"), load_checkpoint(base / "model.pt")
    assert ckpt["scaler"] == start["scaler"]
    assert ckpt["train_config"]["init_from"] == {
        "model": str(base),
        "weights_sha256": weights_digest(start["state_dict"]),
    }
    assert all(torch.allclose(v, start["state_dict"][k], atol=1e-6) for k, v in ckpt["state_dict"].items())


def test_train_init_from_a_model_of_another_network_is_one_line(base, record, tmp_path, capsys):
    _, data = record
    out = tmp_path / "init"
    assert main(["train", "--data", str(data), "--out", str(out), "--init-from", str(base), "--epochs", "1"]) == 2
    assert "its network differs in filters 16 (this run: 48)" in _one_line(capsys)
    assert not out.exists() or not any(out.iterdir())


def test_a_model_without_friction_input_adapts_on_its_training_friction(base, tmp_path, capsys):
    """As training does: a record of runs at 0.4 and 0.6 fine-tunes the mu = 0.4 model on the
    0.4 runs; a record at 0.6 only, on those, with a note."""
    frame = make_record_frame(8, splits=("train",))
    frame.loc[frame["skill_id"].str[-1].astype(int) >= 4, "friction"] = 0.6
    data = save_record(frame, tmp_path / "mixed")
    assert (
        main(
            [
                "finetune",
                "--model",
                str(base),
                "--data",
                str(data),
                "--out",
                str(tmp_path / "a"),
                "--quiet",
            ]
        )
        == 0
    )
    at_04 = set(frame.loc[frame["friction"] == 0.4, "skill_id"])
    assert set(load_checkpoint(tmp_path / "a" / "model.pt")["finetune"]["skills"]) == at_04
    assert (
        main(["finetune", "--model", str(base), "--data", str(data), "--out", str(tmp_path / "b"), "--skills", "5"])
        == 2
    )
    assert "has only 4 'train' skills at the model's training friction" in _one_line(capsys)
    only_06 = save_record(make_record_frame(4, splits=("train",), friction=0.6), tmp_path / "r06")
    assert (
        main(
            [
                "finetune",
                "--model",
                str(base),
                "--data",
                str(only_06),
                "--out",
                str(tmp_path / "c"),
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        "hold no friction 0.4 (the model's training friction); fine-tuning at the one(s) they hold, 0.6"
        in capsys.readouterr().err
    )


def test_finetune_without_a_model_says_what_every_command_says(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    assert main(["finetune", "--model", str(tmp_path / "run"), "--data", "d", "--out", str(tmp_path / "o")]) == 2
    assert _one_line(capsys) == (
        f"tmskills finetune: error: no trained model at {tmp_path / 'run' / 'model.pt'} (run `tmskills train` first)"
    )
