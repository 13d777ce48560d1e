"""Robot records as data for the learning loop: `tmskills calibrate` on a record (its val runs,
or the train runs of a record the model never saw, at the frictions it holds) and the learning
curve script."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from synthetic_record import make_record_frame, save_record, train_tiny_model

from tmskills.cli import main
from tmskills.errors import UserError
from tmskills.learn import EnergyEstimator
from tmskills.morph import calibration as cal

torch.set_num_threads(2)
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return train_tiny_model(tmp_path_factory.mktemp("base"))


def _run(tmp_path, base):
    """A copy of the base run (calibrate writes into the checkpoint)."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "model.pt").write_bytes((base / "model.pt").read_bytes())
    return run


def test_a_record_without_val_runs_is_calibrated_on_its_train_runs_with_a_note(base, tmp_path, capsys):
    """It said "no 'val' skills at friction [0.4]" (and "at friction []" with --all-frictions)."""
    data = save_record(make_record_frame(12, splits=("train", "test")), tmp_path / "rec")
    run = _run(tmp_path, base)
    for extra in ([], ["--all-frictions"]):
        assert main(["calibrate", "--model", str(run), "--data", str(data), "--level", "0.8", "--json", *extra]) == 0
        captured = capsys.readouterr()
        assert "note: the data has no 'val' skills: calibrating on its 6 'train' skills" in captured.err
        out = json.loads(captured.out)
        assert (out["split"], out["n_skills"], out["frictions"], out["surfaces"]) == ("train", 6, [0.4], ["robot"])
        assert out["test_n_skills"] == 6  # the test runs: coverage, never calibration
    assert cal.load_calibration(run / "model.pt").split == "train"
    assert main(["calibrate", "--model", str(run), "--data", str(data)]) == 2  # 6 skills for 95 %
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot certify" in err
    assert "(the data's 'train' skills, for want of 'val' skills)" in err


def test_a_fine_tuned_model_is_never_calibrated_on_the_runs_it_was_fitted_on(base, tmp_path, capsys):
    data = save_record(make_record_frame(12, splits=("train", "test")), tmp_path / "rec")
    assert (
        main(
            [
                "finetune",
                "--model",
                str(base),
                "--data",
                str(data),
                "--skills",
                "3",
                "--quiet",
                "--epochs",
                "1",
                "--out",
                str(tmp_path / "ft"),
            ]
        )
        == 0
    )
    fitted = EnergyEstimator.load(tmp_path / "ft" / "model.pt").info["finetune"]["skills"]
    capsys.readouterr()
    assert main(["calibrate", "--model", str(tmp_path / "ft"), "--data", str(data), "--level", "0.7", "--json"]) == 0
    captured = capsys.readouterr()
    assert "its 3 'train' skills, which this model was never trained or fine-tuned on" in captured.err
    frame = make_record_frame(12, splits=("train", "test"))
    scored = cal.unseen_train_skills(EnergyEstimator.load(tmp_path / "ft" / "model.pt"), frame)
    assert set(scored["skill_id"]).isdisjoint(fitted) and scored["skill_id"].nunique() == 3
    assert json.loads(captured.out)["n_skills"] == 3


def test_a_record_at_another_friction_is_calibrated_at_its_own_with_a_note(base, tmp_path, capsys):
    data = save_record(make_record_frame(12, friction=0.6), tmp_path / "rec")  # 3 val runs
    run = _run(tmp_path, base)
    assert main(["calibrate", "--model", str(run), "--data", str(data), "--level", "0.5", "--json"]) == 0
    captured = capsys.readouterr()
    assert (
        "hold no friction 0.4 (the model's training friction); calibrating at the one(s) they hold, 0.6" in captured.err
    )
    out = json.loads(captured.out)
    assert (out["split"], out["frictions"], out["n_skills"]) == ("val", [0.6], 3)


def test_data_the_model_was_trained_on_never_lends_its_train_skills():
    """Without val skills, the train skills of the model's own training data are no calibration
    set (they are fitted): refused, as is a record of test runs only."""

    class Stub:
        static_inputs, info = ("f_d_n",), {"train_config": {"train_friction": 0.4}}

        def predict_power_frame(self, df):
            return df["power_w"]

    frame = make_record_frame(8, splits=("train", "test"))
    with pytest.raises(UserError, match="no 'val' skills to calibrate on, and the model was trained on"):
        cal.calibrate(Stub(), frame, 0.5)
    with pytest.raises(UserError, match="and no 'train' skill the model was not fine-tuned on"):
        cal.calibrate(Stub(), make_record_frame(4, splits=("test",)), 0.5, train_is_unseen=True)
    assert cal.calibrate(Stub(), frame, 0.5, train_is_unseen=True).split == "train"


# --------------------------------------------------------------------------- the learning curve


def _learning_curve():
    import importlib.util

    spec = importlib.util.spec_from_file_location("learning_curve", REPO / "scripts" / "learning_curve.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_learning_curve_fits_k_train_runs_and_scores_every_test_run(base, tmp_path, capsys):
    """K = 0 is the model as it is, "all" every train run, a K above them left out with a note;
    a record without plan identities (an older one) is read with a warning; more skills fitted,
    a lower MAPE_sum on this plant that draws 1.5x."""
    data = save_record(make_record_frame(16, splits=("train", "test")), tmp_path / "rec")
    out = tmp_path / "curve"
    assert (
        _learning_curve().main(
            [
                "--model",
                str(base),
                "--data",
                str(data),
                "--out",
                str(out),
                "--ks",
                "0",
                "2",
                "20",
                "all",
                "--lr",
                "1e-2",
                "--draws",
                "2",
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    assert "K = 20 left out: the data has 8 'train' skills" in captured.err
    assert "16 of 16 runs were recorded without their plan identity" in captured.err
    rows = pd.read_csv(out / "learning_curve.csv")
    assert list(rows["k"]) == [0, 2, 2, 8] and set(rows["n_test"]) == {8}
    train_ids = set(make_record_frame(16, splits=("train", "test")).query("split == 'train'")["skill_id"])
    assert all(set(s.split()) <= train_ids for s in rows["skills"].fillna(""))
    assert rows.loc[rows["k"] == 2, "skills"].nunique() == 2  # two draws, two sets of skills
    by_k = rows.groupby("k")["mape_sum"].mean()
    assert by_k[8] < by_k[0], by_k
    assert (out / "learning_curve.png").stat().st_size > 0 and "| 8 | 1 |" in captured.out
    # The plant layers on the same K: the scale layer is the fitted scale (the same MAPE_sum),
    # and every layer at K = 0 is the model as it is.
    fitted = rows[rows["k"] > 0]
    assert np.allclose(fitted["scale_mape_sum"], fitted["scaled_mape_sum"], rtol=1e-6)
    for form in ("scale", "coulomb", "speed"):
        assert rows.loc[rows["k"] == 0, f"{form}_mape_sum"].iloc[0] == rows.loc[rows["k"] == 0, "mape_sum"].iloc[0]
        assert rows[f"{form}_mape_active"].notna().all()


def test_the_learning_curve_without_test_runs_is_one_line_exit_2(base, tmp_path, capsys):
    data = save_record(make_record_frame(4, splits=("train", "val")), tmp_path / "rec")
    result = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "learning_curve.py"),
            "--model",
            str(base),
            "--data",
            str(data),
            "--out",
            str(tmp_path / "c"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert result.returncode == 2 and result.stderr.strip().count("\n") == 0, result.stderr
    assert not (tmp_path / "c").exists()
    assert "learning_curve.py: error: --data" in result.stderr and "no 'test' skills" in result.stderr
