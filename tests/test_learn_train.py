"""Training, windows, checkpoints and the query API (tmskills.learn.train, windows, estimator)."""

import argparse
import re
import sys
import types
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from synthetic_data import make_force_sweep, make_frame

from tmskills import cli
from tmskills.errors import UserError
from tmskills.learn import EnergyEstimator, TrainConfig, energy_from_power, train
from tmskills.learn.checkpoint import (
    SCHEMA_VERSION,
    content_digest,
    load_checkpoint,
    model_file,
    save_checkpoint,
    weights_digest,
)
from tmskills.learn.features import frame_arrays
from tmskills.learn.model import ModelConfig, PowerNet
from tmskills.learn.scaling import Scaler
from tmskills.learn.windows import WindowSet, window_offsets

torch.set_num_threads(2)
REPO = Path(__file__).resolve().parents[1]
FAST = TrainConfig(epochs=2, batch_size=32, lr=1e-3, device="cpu", train_friction=None)  # mixed-mu data


def _self_validated(frame: pd.DataFrame) -> pd.DataFrame:
    """Train and validate on the same skills: the loop must be able to fit what it sees."""
    val = frame.assign(split="val", skill_id=frame["skill_id"] + "-val")
    return pd.concat([frame.assign(split="train"), val], ignore_index=True)


@pytest.fixture(scope="module")
def overfit():
    frame, skills = make_force_sweep(3, (2.0, 5.0, 8.0), 200)
    cfg = TrainConfig(lr=3e-3, epochs=40, batch_size=32, dropout=0.0, friction_input=True, patience=40, device="cpu")
    return train(_self_validated(frame), cfg, progress=False), frame, skills


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    frame, skills = make_frame(6, 250, return_skills=True)
    result = train(frame, FAST, out_dir=out, manifest_hash="abc123", progress=False)
    return out, result, skills


def test_training_fits_a_small_dataset_to_near_zero_error(overfit):
    result, frame, _ = overfit
    power = frame["power_w"].to_numpy()
    constant_mape = 100 * np.mean(np.abs(power - power.mean()) / (power + 3.0))
    best = result.history.loc[result.history["epoch"] == result.best_epoch].iloc[0]
    assert best["val_loss"] < 0.3 * constant_mape  # MAPE on P + 3, %
    assert best["val_mae_w"] < 0.3 * power.std()  # mean absolute error, W
    assert result.history["train_loss"].iloc[-1] < 0.3 * result.history["train_loss"].iloc[0]


def test_trained_estimator_spends_more_energy_when_pressing_harder(overfit):
    """The sweep's motions differ only in f_d, so the fit must have used it."""
    result, _, skills = overfit
    for motion in range(3):
        totals = result.estimator.predict_energy(skills[3 * motion : 3 * motion + 3])[1]
        assert np.all(np.diff(totals) > 0), totals


def test_trained_scores_of_a_window_equal_the_whole_skill_prediction(overfit):
    """Train windows and whole-skill prediction agree on every step the loss scores."""
    result, frame, _ = overfit
    est = result.estimator
    sk = frame_arrays(frame, est.static_inputs)[0]
    x, s = est.scaler.features(sk.features), est.scaler.static(sk.static)
    windows = WindowSet([(x, s, np.zeros(len(x), np.float32))], 100, 10, est.model.receptive_field - 1)
    with torch.no_grad():
        whole = est.model(torch.from_numpy(x)[None], torch.from_numpy(s)[None])[0]
        xb, sb, _, mb = next(windows.batches(len(windows)))
        win = est.model(xb, sb)
    for k, start in enumerate(windows.starts.tolist()):
        steps = torch.arange(100)[mb[k]]
        torch.testing.assert_close(win[k, steps], whole[start + steps], rtol=0, atol=2e-6)


def test_windows_cover_every_step_and_mask_only_steps_without_full_history():
    assert window_offsets(250, 100, 10).tolist()[-1] == 150
    assert window_offsets(255, 100, 10).tolist()[-2:] == [150, 155]
    assert window_offsets(40, 100, 10).tolist() == [0]
    items = [(np.ones((n, 12), np.float32), np.ones(1, np.float32), np.ones(n, np.float32)) for n in (40, 250)]
    ws = WindowSet(items, window=100, stride=10, warmup_steps=42)
    assert ws.mask[0].sum() == 40  # short skill: padding masked out
    assert ws.mask[1].all()  # window at a skill's start: all scored
    assert ws.mask[2, :42].sum() == 0 and ws.mask[2, 42:].all()
    assert ws.labels[ws.starts[0] + torch.arange(100)][40:].eq(0).all()  # padding is zero


def test_training_is_deterministic_for_a_seed():
    frame = make_frame(4, 150)
    a = train(frame, FAST, progress=False).estimator.model.state_dict()
    b = train(frame, FAST, progress=False).estimator.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_training_runs_on_the_recipes_thread_count_and_gives_the_callers_back(monkeypatch):
    """The weights depend on torch's thread count, so the recipe sets it (and records it), not
    the machine; the caller's own setting is restored afterwards."""
    import importlib

    module = importlib.import_module("tmskills.learn.train")
    seen, epoch = [], module.train_epoch
    monkeypatch.setattr(
        module, "train_epoch", lambda *a, **k: (seen.append(torch.get_num_threads()), epoch(*a, **k))[1]
    )
    before = torch.get_num_threads()
    result = train(make_frame(4, 150), replace(FAST, threads=1), progress=False)
    assert seen == [1, 1] and torch.get_num_threads() == before
    assert result.estimator.info["train_config"]["threads"] == 1


def _validation_losses(monkeypatch, losses):
    """Make the validation pass report ``losses`` in turn (the first: the untrained network's)."""
    import importlib

    module = importlib.import_module("tmskills.learn.train")
    queue = iter(losses)
    monkeypatch.setattr(module, "_validate", lambda *args, **kwargs: (next(queue), 0.1))


def test_early_stopping_ends_training_after_patience_epochs_without_progress(monkeypatch):
    _validation_losses(monkeypatch, [5.0, 1.0, 1.0, 1.0, 1.0])
    history = train(make_frame(4, 150), replace(FAST, epochs=10, patience=2), progress=False).history
    assert history["epoch"].tolist() == [1, 2, 3]


@pytest.mark.parametrize("model", ["lstm", "gru"])
def test_recurrent_baselines_train_with_the_same_loop(model):
    frame, skills = make_frame(4, 150, return_skills=True)
    result = train(frame, replace(FAST, model=model, epochs=1), progress=False)
    assert result.estimator.predict_power(skills[0]).shape == (150,)


def test_a_run_writes_model_history_and_loss_curve(run_dir):
    out, result, _ = run_dir
    # No temporary file, staging folder or lock (the run ended cleanly) is left.
    assert {p.name for p in out.iterdir()} == {"model.pt", "history.csv", "loss.png"}
    history = pd.read_csv(out / "history.csv")
    assert list(history.columns) == ["epoch", "train_loss", "val_loss", "val_mae_w", "time_s"]
    ckpt = load_checkpoint(out / "model.pt")
    assert ckpt["schema_version"] == SCHEMA_VERSION and ckpt["manifest_hash"] == "abc123"
    assert ckpt["train_config"]["lr"] == FAST.lr and ckpt["dt_s"] == pytest.approx(0.01)


def test_checkpoint_round_trip_gives_identical_predictions(run_dir):
    out, result, skills = run_dir
    loaded = EnergyEstimator.load(out / "model.pt")
    for a, b in zip(loaded.predict_power(skills), result.estimator.predict_power(skills)):
        np.testing.assert_array_equal(a, b)
    resaved = out.parent / "resaved.pt"
    loaded.save(resaved)
    np.testing.assert_array_equal(
        EnergyEstimator.load(resaved).predict_energy(skills)[1], loaded.predict_energy(skills)[1]
    )


def test_energy_is_the_integral_of_power_from_zero(run_dir):
    _, result, skills = run_dir
    est = result.estimator
    power = est.predict_power(skills[0])
    energy, total = est.predict_energy(skills[0])
    assert energy[0] == 0.0 and total == energy[-1]
    np.testing.assert_allclose(energy, np.concatenate([[0], np.cumsum(power[1:]) * 0.01]), atol=1e-12)
    np.testing.assert_allclose(energy_from_power(np.ones(5), np.arange(5) * 0.01), [0, 0.01, 0.02, 0.03, 0.04])


def test_a_batch_of_skills_of_different_lengths_predicts_each_as_alone(run_dir):
    _, result, skills = run_dir
    est = result.estimator
    short = replace(
        skills[1],
        time_s=skills[1].time_s[:90],
        position_m=skills[1].position_m[:90],
        quat=skills[1].quat[:90],
        twist=skills[1].twist[:90],
    )
    batch = est.predict_power([skills[0], short, skills[2]], batch_size=2)
    assert [len(p) for p in batch] == [250, 90, 250]
    np.testing.assert_allclose(batch[1], est.predict_power(short), atol=1e-6)
    energies, totals = est.predict_energy([skills[0], short])
    assert totals.shape == (2,) and len(energies[1]) == 90


def test_frame_prediction_matches_skill_prediction_row_by_row(run_dir):
    _, result, skills = run_dir
    frame = make_frame(6, 250)
    pred = result.estimator.predict_power_frame(frame.iloc[::-1])
    first = frame.index[frame["skill_id"] == skills[0].meta["skill_id"]]
    np.testing.assert_allclose(pred.loc[first].to_numpy(), result.estimator.predict_power(skills[0]), atol=1e-6)


def test_desired_force_and_friction_change_the_untrained_estimators_prediction():
    _, skills = make_frame(1, 120, return_skills=True)
    torch.manual_seed(0)
    scaler = Scaler([0.0] * 12, [1.0] * 12, [5.0, 0.4], [2.0, 0.1], 1.1, 0.05)
    est = EnergyEstimator(PowerNet(ModelConfig(n_static=2)), scaler, ("f_d_n", "friction"))
    base = est.predict_power(skills[0])
    assert np.all(base != est.predict_power(replace(skills[0], force_n=skills[0].force_n + 2)))
    other_mu = replace(skills[0], meta=dict(skills[0].meta, friction=0.7))
    assert np.all(base != est.predict_power(other_mu))


def test_skill_at_another_sample_rate_is_refused(run_dir):
    _, result, skills = run_dir
    with pytest.raises(ValueError, match="resample"):
        result.estimator.predict_power(replace(skills[0], time_s=skills[0].time_s * 0.1))


def _tamper(src: Path, dst: Path, **changes) -> Path:
    """A checkpoint with some fields changed and re-signed, as a (newer) writer would save it."""
    ckpt = torch.load(src, weights_only=True)
    ckpt.update(changes)
    save_checkpoint(dst, ckpt)
    return dst


@pytest.mark.parametrize("version", [SCHEMA_VERSION - 1, SCHEMA_VERSION + 1])
def test_checkpoint_of_another_schema_version_is_refused_clearly(run_dir, tmp_path, version):
    """An older checkpoint (two hashes of the weights) or a newer one: one line naming the fix."""
    out, _, _ = run_dir
    bad = _tamper(out / "model.pt", tmp_path / "old.pt", schema_version=version)
    with pytest.raises(ValueError, match=f"schema version {version}.*retrain with `tmskills train`"):
        EnergyEstimator.load(bad)


def test_the_weights_have_one_hash_that_the_content_hash_and_a_calibration_both_use(run_dir):
    """Changing one weight changes the weights' hash, and with it the checkpoint's digest."""
    out, _, _ = run_dir
    ckpt = load_checkpoint(out / "model.pt")
    before = (weights_digest(ckpt["state_dict"]), content_digest(ckpt))
    name = sorted(ckpt["state_dict"])[0]
    ckpt["state_dict"][name] = ckpt["state_dict"][name] + 1e-6
    after = (weights_digest(ckpt["state_dict"]), content_digest(ckpt))
    assert before[0] != after[0] and before[1] != after[1]


def test_checkpoint_with_other_input_features_is_refused_clearly(run_dir, tmp_path):
    out, _, _ = run_dir
    bad = _tamper(out / "model.pt", tmp_path / "feat.pt", features=["x", "y"])
    with pytest.raises(ValueError, match="input features"):
        EnergyEstimator.load(bad)


NOT_CHECKPOINTS = {  # what a user may pass as --model by mistake
    "text": b"not a checkpoint",
    "a CSV": b"t_s,power_w\n0.0,1.5\n",  # torch.load raised IndexError: a traceback before
    "random bytes": np.random.default_rng(0).bytes(3000),
    "an empty file": b"",
    "a zip of something else": None,
}


@pytest.mark.parametrize("command", ["evaluate", "calibrate"])
@pytest.mark.parametrize("kind", list(NOT_CHECKPOINTS))
def test_a_file_that_is_no_checkpoint_is_one_line(tmp_path, capsys, command, kind):
    path = tmp_path / "junk.pt"
    if NOT_CHECKPOINTS[kind] is None:
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("notes.txt", "mine")
    else:
        path.write_bytes(NOT_CHECKPOINTS[kind])
    assert cli.main([command, "--model", str(path), "--data", str(tmp_path / "data")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{path}: not a readable tmskills estimator checkpoint" in err


def test_a_run_folder_and_its_model_pt_name_the_same_checkpoint(tmp_path):
    (tmp_path / "model.pt").write_bytes(b"")
    assert model_file(tmp_path) == tmp_path / "model.pt" == model_file(tmp_path / "model.pt")
    assert model_file(str(tmp_path)) == tmp_path / "model.pt"


@pytest.mark.parametrize("where", ["a run folder without model.pt", "no such file"])
def test_a_missing_checkpoint_is_one_line_saying_how_to_make_one(tmp_path, where):
    path = tmp_path / "run"
    if where == "a run folder without model.pt":
        path.mkdir()
    with pytest.raises(UserError) as caught:
        model_file(path)
    message = str(caught.value)
    expected = path / "model.pt" if path.is_dir() else path
    assert message == f"no trained model at {expected} (run `tmskills train` first)"


def test_configs_train_toml_holds_the_trainconfig_defaults():
    assert TrainConfig.load(REPO / "configs" / "train.toml") == TrainConfig()
    assert TrainConfig.load(REPO / "configs" / "train.toml", lr=0.5, epochs=None).lr == 0.5
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.load(None, learning_rate=1.0)
    with pytest.raises(ValueError, match="model"):
        TrainConfig(model="transformer")


def test_train_command_reads_the_dataset_and_writes_the_run(monkeypatch, tmp_path, capsys):
    from tmskills.commands import train as command

    frame = make_frame(4, 150)
    fake = types.ModuleType("tmskills.data")
    fake.load_dataset = lambda path: frame
    fake.manifest_of = lambda path: {"dataset": str(path)}
    monkeypatch.setitem(sys.modules, "tmskills.data", fake)
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    args = parser.parse_args(
        [
            "--data",
            "somewhere",
            "--out",
            str(tmp_path),
            "--epochs",
            "1",
            "--model",
            "gru",
            "--friction-input",
            "--quiet",
            "--device",
            "cpu",
        ]
    )
    assert command.run(args) == 0
    ckpt = load_checkpoint(tmp_path / "model.pt")
    assert ckpt["model_config"]["kind"] == "gru" and ckpt["static_inputs"] == ["f_d_n", "friction"]
    assert len(ckpt["manifest_hash"]) == 64 and "best epoch 1" in capsys.readouterr().out


def test_bfloat16_inference_stays_within_milliwatts_of_float32(overfit, tmp_path):
    result, _, skills = overfit
    result.estimator.save(tmp_path / "m.pt")
    fast = EnergyEstimator.load(tmp_path / "m.pt", precision="bfloat16")
    for a, b in zip(fast.predict_power(skills), result.estimator.predict_power(skills)):
        assert np.abs(a - b).max() < 5e-3


def test_validation_loss_is_the_reported_mape_metric():
    """The loss training reports on the validation skill is the ``mape`` the evaluation prints.

    One definition (``metrics.shifted_ape_pct``): the last epoch's validation loss, computed
    on encoded windows in float32, equals ``mape_shifted_pct`` of the estimator's prediction.
    """
    from tmskills.learn.metrics import mape_shifted_pct

    frame = make_frame(4, 200, splits=("train", "train", "train", "val"))
    cfg = replace(FAST, epochs=1, patience=1)
    result = train(frame, cfg, progress=False)
    val = frame[frame["split"] == "val"]
    pred = result.estimator.predict_power_frame(val).to_numpy()
    reported = mape_shifted_pct(pred, val["power_w"].to_numpy())
    assert result.history["val_loss"].iloc[-1] == pytest.approx(reported, rel=1e-4)


# ----------------------------------------------------------------- checkpoint and run integrity
def test_flipped_bytes_in_a_checkpoint_are_refused(run_dir, tmp_path):
    """Flipped bytes would change every metric silently: the checksum catches any change to a
    weight or a field, wherever in the file it lands."""
    out, _, _ = run_dir
    payload = bytearray((out / "model.pt").read_bytes())
    rng = np.random.default_rng(0)
    refused = 0
    for trial in range(20):
        bad = bytearray(payload)
        at = int(rng.integers(len(bad)))
        bad[at] ^= 1 << int(rng.integers(8))
        path = tmp_path / f"flip{trial}.pt"
        path.write_bytes(bytes(bad))
        with pytest.raises(ValueError) as info:
            EnergyEstimator.load(path)
        refused += 1
        assert "\n" not in str(info.value) and str(path) in str(info.value)
    assert refused == 20


def test_nan_weights_missing_fields_and_wrong_shapes_are_one_line_errors(run_dir, tmp_path):
    out, _, _ = run_dir
    ckpt = torch.load(out / "model.pt", weights_only=True)
    name = next(iter(ckpt["state_dict"]))
    nan_weights = {**ckpt["state_dict"], name: torch.full_like(ckpt["state_dict"][name], float("nan"))}
    cases = {
        "nan.pt": ({"state_dict": nan_weights}, "non-finite weights"),
        "shape.pt": ({"model_config": {**ckpt["model_config"], "filters": 8}}, "does not fit"),
        "fields.pt": ({"model_config": {**ckpt["model_config"], "layers": 9}}, "does not fit"),
    }
    for file, (changes, words) in cases.items():
        with pytest.raises(ValueError, match=words):
            EnergyEstimator.load(_tamper(out / "model.pt", tmp_path / file, **changes))
    del ckpt["scaler"]
    save_checkpoint(tmp_path / "noscaler.pt", ckpt)
    with pytest.raises(ValueError, match="lacks"):
        EnergyEstimator.load(tmp_path / "noscaler.pt")


def test_identical_trainings_write_identical_checkpoint_bytes(tmp_path):
    frame = make_frame(4, 150)
    cfg = replace(FAST, epochs=1)
    for name in ("a", "b"):
        train(frame, cfg, out_dir=tmp_path / name, progress=False)
    assert (tmp_path / "a" / "model.pt").read_bytes() == (tmp_path / "b" / "model.pt").read_bytes()


def test_a_run_folder_is_not_overwritten_silently(tmp_path):
    frame = make_frame(4, 150)
    cfg = replace(FAST, epochs=1)
    train(frame, cfg, out_dir=tmp_path, progress=False)
    with pytest.raises(ValueError, match="--overwrite"):
        train(frame, replace(cfg, model="gru"), out_dir=tmp_path, progress=False)
    assert load_checkpoint(tmp_path / "model.pt")["model_config"]["kind"] == "tcn"
    train(frame, replace(cfg, model="gru"), out_dir=tmp_path, progress=False, overwrite=True)
    assert load_checkpoint(tmp_path / "model.pt")["model_config"]["kind"] == "gru"


def test_nan_labels_stop_training_before_it_starts(tmp_path):
    frame = make_frame(4, 150)
    frame.loc[frame.index[10], "power_w"] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        train(frame, FAST, out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "history.csv").exists()


@pytest.mark.parametrize(
    "column, value, words",
    [
        ("split", "trian", "column split holds 'trian' for 1 skill(s) (synthetic-001)"),
        ("friction", np.nan, "column friction holds NaN, inf or a value <= 0 for 1 skill(s) (synthetic-001)"),
    ],
)
def test_an_unknown_split_or_a_nan_friction_is_refused_not_dropped(tmp_path, column, value, words):
    """A frame built in Python (load_dataset refuses such rows by shard): skill 1 would have
    left training without a word, in no split or at no friction."""
    frame = make_frame(4, 150)
    frame.loc[frame["skill_id"] == "synthetic-001", column] = value
    with pytest.raises(ValueError, match=re.escape(words)):
        train(frame, TrainConfig(epochs=1, device="cpu"), out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "model.pt").exists()


@pytest.mark.parametrize("split", ["train", "val"])
def test_labels_below_the_log_transforms_domain_stop_training_before_it_starts(tmp_path, split):
    """A robot record's start transient (-9.5 W) once made training "diverge" on a NaN loss."""
    frame = make_frame(4, 150)
    frame.loc[frame.index[frame["split"] == split][3], "power_w"] = -9.5
    with pytest.raises(ValueError, match=f"1 {split} skill.*-9.5 W.*log"):
        train(frame, FAST, out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "history.csv").exists()


def test_a_diverging_training_stops_with_a_clear_error(monkeypatch, tmp_path):
    """A NaN loss (as a too-large learning rate gives) stops training; it used to write a NaN
    history and crash later with an IndexError."""
    import importlib

    module = importlib.import_module("tmskills.learn.train")
    monkeypatch.setattr(module, "train_epoch", lambda *args, **kwargs: float("nan"))
    with pytest.raises(ValueError, match="diverged at epoch 1"):
        train(make_frame(4, 150), FAST, out_dir=tmp_path, progress=False)
    assert not (tmp_path / "model.pt").exists()


@pytest.mark.parametrize(
    "bad",
    [
        dict(kernel_size=0),
        dict(dilations=(0,)),
        dict(dilations=()),
        dict(dropout=float("nan")),
        dict(decoder_hidden=0),
        dict(epochs=0),
        dict(lr=float("inf")),
        dict(window=20),
        dict(device="tpu"),
        dict(threads=0),
    ],
)
def test_impossible_training_settings_are_refused_up_front(bad):
    with pytest.raises(ValueError):
        TrainConfig(**bad)


def test_the_paper_preset_is_the_papers_recipe_and_the_default_is_the_tuned_one():
    config = REPO / "configs" / "train.toml"
    paper = TrainConfig.load(config, preset="paper")
    assert (paper.lr, paper.lr_schedule, paper.epochs, paper.patience) == (1e-4, "constant", 20, 5)
    assert (paper.kernel_size, list(paper.dilations), paper.filters, paper.window) == (4, [1, 2, 4], 64, 100)
    default = TrainConfig.load(config)
    assert (default.lr, default.lr_schedule, default.epochs) == (2e-3, "cosine", 17)
    assert TrainConfig.load(config, preset="paper", lr=3e-4).lr == 3e-4  # a flag still wins
    with pytest.raises(UserError, match="no training preset 'nope'"):
        TrainConfig.load(config, preset="nope")


def test_the_cosine_schedule_falls_from_the_peak_to_zero_over_all_epochs():
    from tmskills.learn.train import lr_schedule

    optimizer = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=2e-3)
    cfg = replace(FAST, lr=2e-3, lr_schedule="cosine", epochs=3)
    schedule = lr_schedule(optimizer, cfg, steps_per_epoch=10)
    rates = []
    for _ in range(30):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        schedule.step()
    assert rates[0] == pytest.approx(2e-3) and optimizer.param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)
    assert all(a >= b for a, b in zip(rates, rates[1:]))
    assert lr_schedule(optimizer, replace(cfg, lr_schedule="constant"), 10) is None


def test_train_fraction_trains_on_a_seeded_share_of_the_skills():
    frame = make_frame(6, 150)
    half = replace(FAST, train_fraction=0.5)
    a = train(frame, half, progress=False).estimator.model.state_dict()
    b = train(frame, half, progress=False).estimator.model.state_dict()
    full = train(frame, FAST, progress=False).estimator.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], full[k]) for k in a)
    with pytest.raises(UserError, match="train_fraction"):
        replace(FAST, train_fraction=0.0)


def _scaler_with(ckpt, **changes):
    scaler = dict(ckpt["scaler"])
    for key, (index, value) in changes.items():
        scaler[key] = value if index is None else [*scaler[key][:index], value, *scaler[key][index + 1 :]]
    return scaler


# A checkpoint forged whole (its checksum rewritten to fit): field -> value, and the words.
FORGED = {
    "feature std 0": (lambda c: {"scaler": _scaler_with(c, feature_std=(0, 0.0))}, "feature_std"),
    "label std NaN": (lambda c: {"scaler": _scaler_with(c, label_std=(None, float("nan")))}, "label_std"),
    "static mean inf": (lambda c: {"scaler": _scaler_with(c, static_mean=(0, float("inf")))}, "static_mean"),
    "label std 1e-300": (lambda c: {"scaler": _scaler_with(c, label_std=(None, 1e-300))}, "scaler.label_std is 1e-300"),
    "label mean 1e300": (lambda c: {"scaler": _scaler_with(c, label_mean=(None, 1e300))}, "scaler.label_mean is 1e"),
    "feature std 1e300": (
        lambda c: {"scaler": _scaler_with(c, feature_std=(3, 1e300))},
        r"scaler.feature_std\[3\] is 1e",
    ),
    "static std 1e-300": (lambda c: {"scaler": _scaler_with(c, static_std=(0, 1e-300))}, "scaler.static_std is 1e-300"),
    "scaler of another length": (
        lambda c: {"scaler": _scaler_with(c, feature_mean=(None, [0.0]), feature_std=(None, [1.0]))},
        "statistics for",
    ),
    "scaler fields missing": (lambda c: {"scaler": {"feature_mean": [0.0]}}, "scaler"),
    "static_inputs a number": (lambda c: {"static_inputs": 5}, "static_inputs must be a list"),
    "dt_s a string": (lambda c: {"dt_s": "fast"}, "dt_s must be a number"),
    "dt_s of a minute": (lambda c: {"dt_s": 60.0}, "dt_s"),
    "model_config a number": (lambda c: {"model_config": 5}, "model_config must be a table"),
    "calibration a list": (lambda c: {"calibration": [1.0]}, "calibration must be a table"),
}


@pytest.mark.parametrize("case", list(FORGED))
def test_a_checkpoint_forged_past_its_checksum_is_refused_in_one_line(run_dir, tmp_path, case):
    """A scaler with std 0 or NaN would make every prediction NaN without a word."""
    out, _, _ = run_dir
    change, words = FORGED[case]
    bad = _tamper(out / "model.pt", tmp_path / "forged.pt", **change(torch.load(out / "model.pt", weights_only=True)))
    with pytest.raises(UserError, match=words) as info:
        EnergyEstimator.load(bad)
    assert "\n" not in str(info.value) and str(bad) in str(info.value)
