"""Metrics, the expert on dataset rows, evaluation tables and fine-tuning (tmskills.learn.metrics,
evaluate, finetune; tmskills evaluate)."""

import argparse
import json
import math
import sys
import types

import numpy as np
import pandas as pd
import pytest
import torch
from synthetic_data import make_frame, skill_rows

from tmskills.data.record import skill_of_rows
from tmskills.learn import TrainConfig, train
from tmskills.learn import evaluate as ev
from tmskills.learn.finetune import FinetuneConfig, finetune, pick_skills
from tmskills.learn.metrics import (
    mape_active_pct,
    mape_shifted_pct,
    mape_sum_pct,
    mean_std,
    mse_encoded,
    mse_w2,
    skill_metrics,
)
from tmskills.learn.scaling import Scaler
from tmskills.skill import Skill

torch.set_num_threads(2)
UNIT = Scaler([0.0] * 12, [1.0] * 12, [0.0], [1.0], 0.0, 1.0)  # encoded label = log(y + 3)


@pytest.fixture(scope="module")
def estimator():
    """A tiny TCN, one epoch on synthetic skills (relabelled mu = 0.4, the friction the
    default model trains at): enough to exercise the plumbing."""
    cfg = TrainConfig(
        epochs=1, batch_size=32, lr=1e-3, device="cpu", filters=16, decoder_hidden=16, train_friction=None
    )
    return train(make_frame(6, 150).assign(friction=0.4), cfg, progress=False).estimator


def _evaluation_frame() -> pd.DataFrame:
    """Synthetic skills relabelled as the dataset's test, zero-shot and friction-repeat sets."""
    frame = make_frame(12, 150, seed=1, splits=("x",))
    sets = {
        0: ("curved", "test", 0.4),
        1: ("curved", "test", 0.3),
        2: ("planar", "zeroshot", 0.4),
        3: ("inclined", "zeroshot", 0.4),
    }
    index = frame["skill_id"].str[-3:].astype(int) % 4
    for k, (surface, split, mu) in sets.items():
        frame.loc[index == k, ["surface", "split", "friction"]] = surface, split, mu
    return frame


# --------------------------------------------------------------------------- metrics


def test_trajectory_metrics_on_hand_made_arrays():
    """Errors (0, 1, 2) W on a 1 W label: MSE 5/3 W^2; MAPE of P + 3 = mean(0, 1, 2) / 4 = 25 %."""
    true, pred = np.ones(3), np.array([1.0, 2.0, 3.0])
    assert mse_w2(pred, true) == pytest.approx(5 / 3)
    assert mape_shifted_pct(pred, true) == pytest.approx(25.0)


def test_active_mape_skips_near_zero_labels_and_is_nan_without_active_steps():
    """Steps with |y| < 0.05 W are left out: 0.5 W off on 1 W and 1 W off on 2 W give 50 %."""
    true, pred = np.array([0.0, 0.02, 1.0, 2.0]), np.array([5.0, 5.0, 1.5, 1.0])
    assert mape_active_pct(pred, true) == pytest.approx(50.0)
    assert mape_active_pct(pred, -true) == pytest.approx(100 * (2.5 / 1 + 3 / 2) / 2)  # |y| counts
    assert math.isnan(mape_active_pct(np.ones(3), np.zeros(3)))


def test_encoded_mse_is_measured_in_the_scalers_log_space():
    """With mean 0, std 1 the code is log(y + 3): e - 3 and e^2 - 3 W are 1 apart; std 2 halves it."""
    pred, true = np.array([np.e - 3.0]), np.array([np.e**2 - 3.0])
    half = Scaler([0.0] * 12, [1.0] * 12, [0.0], [1.0], 5.0, 2.0)
    assert mse_encoded(pred, true, UNIT) == pytest.approx(1.0)
    assert mse_encoded(pred, true, half) == pytest.approx(0.25)


def test_mape_sum_compares_integrated_budgets():
    """1 W for 1 s is 1 J; predicting 1.1 W throughout is 10 % off, whatever the step errors."""
    t = np.arange(101) * 0.01
    m = skill_metrics(np.full(101, 1.1), np.ones(101), t, UNIT)
    assert m["energy_true_j"] == pytest.approx(1.0) and m["energy_pred_j"] == pytest.approx(1.1)
    assert m["mape_sum"] == pytest.approx(10.0)
    assert mape_sum_pct(0.9, 1.0) == pytest.approx(10.0)


def test_mean_std_over_skills_is_the_population_std_and_ignores_nan():
    assert mean_std([1.0, 3.0, float("nan")]) == {"mean": 2.0, "std": 1.0}
    assert math.isnan(mean_std([float("nan")])["mean"])


# --------------------------------------------------------------------------- expert on rows


def test_expert_budget_of_dataset_rows_is_mu_f_times_path_length(estimator):
    """0.2 m at 0.05 m/s with 5 N at mu = 0.4 is 0.4 J; a 0.2 W label over 4 s is 0.8 J: 50 % off."""
    t = np.round(np.arange(401) * 0.01, 9)
    twist = np.zeros((len(t), 6))
    twist[:, 1] = 0.05
    pos = np.stack([np.full_like(t, 0.5), 0.05 * t, np.full_like(t, 0.1)], axis=1)
    skill = Skill(
        t,
        pos,
        np.tile([0.0, 1.0, 0.0, 0.0], (len(t), 1)),
        twist,
        force_n=5.0,
        meta={"surface": "planar", "friction": 0.4, "pattern": "line", "skill_id": "known"},
    )
    rows = skill_rows(skill, "test", np.full(len(t), 0.2))
    rebuilt = skill_of_rows(rows.iloc[::-1])
    np.testing.assert_array_equal(rebuilt.twist, skill.twist)
    result = ev.per_skill(estimator, rows).iloc[0]
    assert result["energy_expert_j"] == pytest.approx(0.4, rel=1e-12)
    assert result["energy_true_j"] == pytest.approx(0.8, rel=1e-12)
    assert result["expert_mape_sum"] == pytest.approx(50.0)


# --------------------------------------------------------------------------- evaluation


def test_evaluation_has_the_paper_tables_friction_and_finetuned_sets(estimator):
    results, skills = ev.evaluate(
        estimator,
        _evaluation_frame(),
        baselines={"gru": estimator},
        friction_model=estimator,
        finetune_k=1,
        finetune_config=FinetuneConfig(epochs=1),
    )
    for name in ("test", "planar", "inclined"):
        assert results[name]["n_skills"] == 3
        assert set(results[name]["model"]) >= {"mse_w2", "mse_encoded", "mape", "mape_sum"}
        assert set(results[name]["model"]["mape"]) == {"mean", "std"}
        assert set(results[name]["expert"]) == {"mape_sum"}
        assert results[name]["gru"] == results[name]["model"]  # the same network scored twice
    assert set(results["friction"]) == {"0.3"} and "friction_model" in results["friction"]["0.3"]
    tuned = results["finetuned"]["planar"]
    assert tuned["n_skills"] == 2 and tuned["skills"][0] not in set(
        skills[(skills["set"] == "finetuned-planar")]["skill_id"]
    )  # fitted skills not scored
    assert tuned["scale"] > 0 and math.isfinite(tuned["scaled"]["mape_sum"]["mean"])
    text = ev.markdown_tables(results)
    for figure in (
        "Table 1",
        "Table 2",
        "7.93",
        "2.28",
        "116",
        "14.98",
        "11.57",
        "11.48",
        "9.53",
        "fine-tuning",
        "μ = 0.3",
        "fitted on the K",
    ):
        assert figure in text
    assert json.loads(ev.to_json(results))["paper"]["test"]["model"]["mape"] == 7.93


def test_evaluate_command_prints_json_and_writes_results_and_pictures(estimator, tmp_path, monkeypatch, capsys):
    from tmskills.commands import evaluate as command

    estimator.save(tmp_path / "model.pt")
    frame = _evaluation_frame()
    fake = types.ModuleType("tmskills.data")
    fake.load_dataset = lambda path, splits=None: frame[frame["split"].isin(list(splits))]
    fake.manifest_of = lambda path: {}
    monkeypatch.setitem(sys.modules, "tmskills.data", fake)
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    assert command.run(parser.parse_args(["--model", str(tmp_path), "--data", "x", "--json"])) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["test"]["n_skills"] == 3 and "mean" in out["planar"]["model"]["mape_sum"]
    assert {"results.json", "results.csv", "eval"} <= {p.name for p in tmp_path.iterdir()}
    assert {p.name for p in (tmp_path / "eval").iterdir()} == {
        "power_curved.png",
        "power_planar.png",
        "power_inclined.png",
    }
    per_skill = pd.read_csv(tmp_path / "results.csv")
    assert per_skill.groupby("set")["skill_id"].nunique().to_dict() == {
        "test": 3,
        "planar": 3,
        "inclined": 3,
        "friction": 3,
    }


# --------------------------------------------------------------------------- any dataset's splits


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def model_dir(estimator, tmp_path):
    estimator.save(tmp_path / "run" / "model.pt")
    return tmp_path / "run"


def test_a_robot_records_test_split_is_scored_with_its_own_table_and_picture(model_dir, tmp_path, capsys):
    """A record (one plant, one friction, no zero-shot surface, no curved test split) is scored
    on its test runs: a set named after it, every test skill in it, a picture, exit 0."""
    from synthetic_record import make_record_frame, record_ids, save_record

    from tmskills.cli import main

    frame = make_record_frame()
    data = save_record(frame, tmp_path / "rec")
    assert main(["evaluate", "--model", str(model_dir), "--data", str(data)]) == 0
    out = capsys.readouterr().out
    assert "robot-test (μ = 0.4)" in out and "Table 1" not in out
    results = json.loads((model_dir / "results.json").read_text())
    assert results["sets"] == {"robot-test": {"surface": "robot", "split": "test", "friction": 0.4}}
    assert results["robot-test"]["n_skills"] == len(record_ids(frame, "test")) == 3
    assert all(math.isfinite(results["robot-test"]["model"][k]["mean"]) for k in ("mape", "mape_sum"))
    per_skill = pd.read_csv(model_dir / "results.csv")
    assert sorted(per_skill["skill_id"]) == record_ids(frame, "test")  # never a train run
    assert {p.name for p in (model_dir / "eval").iterdir()} == {"power_robot-test.png"}


def test_a_record_at_two_frictions_is_one_set_per_friction(estimator):
    from synthetic_record import make_record_frame

    frame = make_record_frame(8, splits=("test",))
    frame.loc[frame["skill_id"].str[-1].astype(int) % 2 == 1, "friction"] = 0.6
    results, skills = ev.evaluate(estimator, frame)
    assert set(results["sets"]) == {"robot-test-mu0.4", "robot-test-mu0.6"}
    assert results["robot-test-mu0.4"]["n_skills"] + results["robot-test-mu0.6"]["n_skills"] == 8


def test_procedural_surfaces_are_one_set_per_family_and_a_collections_test_split_is_not_refitted(estimator):
    """Held-out families of many surfaces (ridges-5000, ridges-5001, ...) are one table each, not
    one per surface; a collection's own test split is scored, and fine-tuned only for a record
    (a collection's train skills are what the model was trained on)."""
    from tmskills.cell.procedural import FAMILIES

    assert tuple(FAMILIES) == ev._FAMILIES
    frame = make_frame(12, 150, seed=2, splits=("zeroshot",)).assign(friction=0.4)
    index = frame["skill_id"].str[-3:].astype(int)
    frame["surface"] = [f"ridges-{5000 + i % 3}" if i < 6 else f"waves-{i:04d}" for i in index]
    frame.loc[index >= 9, "split"] = "test"
    frame.loc[(index >= 6) & (index < 9), "split"] = "train"
    results, _ = ev.evaluate(
        estimator, frame, finetune_k=2, finetune_config=FinetuneConfig(epochs=1), finetune_on_train=False
    )
    assert set(results["sets"]) == {"ridges-zeroshot", "waves-test"}
    assert results["ridges-zeroshot"]["n_skills"] == 6 and results["waves-test"]["n_skills"] == 3
    assert set(results["finetuned"]) == {"ridges-zeroshot"}
    assert results["finetuned"]["ridges-zeroshot"]["n_skills"] == 4
    refit, _ = ev.evaluate(estimator, frame, finetune_k=2, finetune_config=FinetuneConfig(epochs=1))
    assert set(refit["finetuned"]) == {"ridges-zeroshot", "waves-test"}


def test_a_dataset_with_nothing_to_score_is_one_line_and_writes_nothing(model_dir, tmp_path, capsys):
    """Only train and val runs: no table at all is the answer, exit 2 (it wrote empty tables
    and crashed in plot_sets, or exited 0 with --no-plots)."""
    from synthetic_record import make_record_frame, save_record

    from tmskills.cli import main

    data = save_record(make_record_frame(4, splits=("train", "val")), tmp_path / "rec")
    for extra in ([], ["--no-plots"], ["--finetune", "2"]):
        assert main(["evaluate", "--model", str(model_dir), "--data", str(data), *extra]) == 2
        err = _one_line(capsys)
        assert "no 'test' or 'zeroshot' skills" in err and "2 train, 2 val" in err
    assert sorted(p.name for p in model_dir.iterdir()) == ["model.pt"]


def test_finetune_on_a_record_fits_its_train_runs_and_scores_all_its_test_runs(model_dir, tmp_path, capsys):
    from synthetic_record import make_record_frame, record_ids, save_record

    from tmskills.cli import main

    frame = make_record_frame()
    data = save_record(frame, tmp_path / "rec")
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(model_dir),
                "--data",
                str(data),
                "--finetune",
                "3",
                "--finetune-epochs",
                "1",
                "--no-plots",
            ]
        )
        == 0
    )
    tuned = json.loads((model_dir / "results.json").read_text())["finetuned"]["robot-test"]
    assert tuned["k"] == 3 and set(tuned["skills"]) <= set(record_ids(frame, "train"))
    assert len(tuned["skills"]) == 3 and tuned["n_skills"] == len(record_ids(frame, "test"))
    assert "Table 2 after fine-tuning" in capsys.readouterr().out
    # More than the record's six train runs: one line, nothing (re)written.
    (model_dir / "results.json").unlink()
    assert main(["evaluate", "--model", str(model_dir), "--data", str(data), "--finetune", "7", "--no-plots"]) == 2
    assert "cannot fine-tune on 7 skills: the data has 6 'train' skills on robot" in _one_line(capsys)
    assert not (model_dir / "results.json").exists()


def test_finetune_with_nothing_to_finetune_for_and_friction_model_without_repeats_are_one_line(estimator):
    curved = _evaluation_frame()
    curved = curved[curved["surface"] == "curved"]
    with pytest.raises(ValueError, match="no zero-shot surface and no test split"):
        ev.evaluate(estimator, curved, finetune_k=1)
    from synthetic_record import make_record_frame

    with pytest.raises(ValueError, match=r"--friction-model .* \(a robot record holds one friction\)"):
        ev.evaluate(estimator, make_record_frame(4, splits=("test",)), friction_model=estimator)


def test_a_model_that_predicts_inf_is_refused_not_scored_as_null(estimator):
    """A scaler built in Python past the checkpoint's checks (label mean 1e300): no metric is
    a number, so there is no table to write."""
    broken = ev.EnergyEstimator(
        estimator.model,
        Scaler(**{**estimator.scaler.to_dict(), "label_mean": 1e300}),
        estimator.static_inputs,
        estimator.dt_s,
    )
    with pytest.raises(ValueError, match="predicts NaN or inf power for 3 skill"):
        ev.evaluate(broken, _evaluation_frame())


def test_a_checkpoint_with_a_scaler_of_1e300_is_refused_by_evaluate_in_one_line(model_dir, tmp_path, capsys):
    from synthetic_record import make_record_frame, save_record

    from tmskills.cli import main
    from tmskills.learn.checkpoint import load_checkpoint, save_checkpoint

    ckpt = load_checkpoint(model_dir / "model.pt")
    for field, value in (("label_std", 1e300), ("label_std", 1e-300)):
        save_checkpoint(tmp_path / "bad.pt", {**ckpt, "scaler": {**ckpt["scaler"], field: value}})
        data = save_record(make_record_frame(4), tmp_path / f"rec{value:g}")
        assert main(["evaluate", "--model", str(tmp_path / "bad.pt"), "--data", str(data)]) == 2
        err = _one_line(capsys)
        assert str(tmp_path / "bad.pt") in err and f"scaler.{field} is {value:g}" in err
    assert not (tmp_path / "results.json").exists()


# --------------------------------------------------------------------------- fine-tuning


def test_finetuning_changes_only_the_decoder(estimator):
    """Frozen encoder: its weights stay bit-identical; the decoder moves; the original is kept."""
    before = {k: v.clone() for k, v in estimator.model.state_dict().items()}
    tuned = finetune(estimator, make_frame(2, 150, seed=3), FinetuneConfig(epochs=2, lr=1e-2))
    after = tuned.model.state_dict()
    encoder = [k for k in after if k.startswith("encoder.")]
    decoder = [k for k in after if k.startswith("decoder.")]
    assert encoder and decoder and len(encoder) + len(decoder) == len(after)
    assert all(torch.equal(after[k], before[k]) for k in encoder)
    assert all(not torch.equal(after[k], before[k]) for k in decoder)
    assert all(torch.equal(v, before[k]) for k, v in estimator.model.state_dict().items())


def test_one_fitted_scale_removes_a_pure_bias(estimator):
    """Labels 1.3x the model's own predictions on a zero-shot set: the scale fitted on the K
    skills is 1.3 and the scaled budgets of the others are exact, the pretrained ones 23 % off."""
    frame = make_frame(6, 150, seed=5).assign(friction=0.4, split="zeroshot", surface="planar")
    frame["power_w"] = 1.3 * estimator.predict_power_frame(frame).to_numpy()
    results, _ = ev.evaluate(estimator, frame, finetune_k=2, finetune_config=FinetuneConfig(epochs=1))
    tuned = results["finetuned"]["planar"]
    assert tuned["scale"] == pytest.approx(1.3, rel=1e-9)
    assert tuned["scaled"]["mape_sum"]["mean"] < 1e-6
    assert tuned["pretrained"]["mape_sum"]["mean"] == pytest.approx(100 * 0.3 / 1.3, rel=1e-6)


def test_finetuning_skills_are_drawn_reproducibly_and_never_all():
    frame = make_frame(5, 20)
    assert pick_skills(frame, 2) == pick_skills(frame, 2) and len(set(pick_skills(frame, 2))) == 2
    with pytest.raises(ValueError, match="evaluate on the rest"):
        pick_skills(frame, 5)


def test_default_zero_shot_surfaces_are_planned_independently():
    """Each surface draws its own seeds (so its own paths, f_d, speeds and durations): the
    planar and inclined rows of Table 2 are two pieces of evidence, not one plan twice. The
    curved surface keeps seeds 0, 1, ... so its data stays comparable."""
    from importlib.resources import files

    from tmskills.data.config import jobs_for, load_config

    jobs = [j for j in jobs_for(load_config(files("tmskills.configs") / "collect.toml")) if j.friction == 0.4]
    seeds = {s: {j.seed for j in jobs if j.surface == s} for s in ("curved", "planar", "inclined")}
    assert min(seeds["curved"]) == 0
    assert not seeds["planar"] & seeds["inclined"] and not seeds["curved"] & seeds["planar"]
    draws = {
        s: {(j.pattern, j.force_n, j.speed_m_s, j.duration_s) for j in jobs if j.surface == s}
        for s in ("planar", "inclined")
    }
    assert not draws["planar"] & draws["inclined"]


def test_height_field_zero_shot_sets_repeat_the_box_sets_plans():
    """planar_hfield / inclined_hfield are a paired comparison: the very plans (seeds and
    draws) of planar / inclined, on the same patch compiled to a height field."""
    from importlib.resources import files

    from tmskills.data.config import jobs_for, load_config

    jobs = [j for j in jobs_for(load_config(files("tmskills.configs") / "collect.toml")) if j.friction == 0.4]
    for box in ("planar", "inclined"):
        plans = {
            s: [(j.pattern, j.seed, j.force_n, j.speed_m_s, j.duration_s, j.split) for j in jobs if j.surface == s]
            for s in (box, f"{box}_hfield")
        }
        assert plans[box] and plans[box] == plans[f"{box}_hfield"]


def test_default_friction_repeats_are_the_main_frictions_first_skills_with_their_splits():
    """Friction transfer compares like with like: the skills at mu = 0.3 / 0.5 are the first
    skills of each pattern at mu = 0.4 (same seed, draws and split); zero-shot is not repeated."""
    from importlib.resources import files

    from tmskills.data.config import jobs_for, load_config

    jobs = jobs_for(load_config(files("tmskills.configs") / "collect.toml"))
    main = {(j.surface, j.pattern, j.seed): j for j in jobs if j.friction == 0.4}
    for mu in (0.3, 0.5):
        repeats = [j for j in jobs if j.friction == mu]
        assert repeats and {j.surface for j in repeats} == {"curved"}
        for j in repeats:
            twin = main[(j.surface, j.pattern, j.seed)]
            assert (twin.split, twin.force_n, twin.speed_m_s, twin.duration_s) == (
                j.split,
                j.force_n,
                j.speed_m_s,
                j.duration_s,
            )
    assert len([j for j in jobs if j.friction == 0.3]) < len([j for j in jobs if j.friction == 0.4])


def test_evaluating_other_data_into_the_run_folder_is_refused_not_overwriting_its_results(model_dir, tmp_path, capsys):
    """The run folder's results.json is one dataset's evaluation: another dataset without --out
    would replace it (docs/franka.md's robot record after make evaluate). Refused in one line,
    the results left as they were; --out takes it, and the same data again is re-evaluated."""
    from synthetic_record import make_record_frame, save_record

    from tmskills.cli import main

    first = save_record(make_record_frame(), tmp_path / "rec")
    other = save_record(make_record_frame(), tmp_path / "rec2")
    assert main(["evaluate", "--model", str(model_dir), "--data", str(first), "--no-plots"]) == 0
    capsys.readouterr()
    before = (model_dir / "results.json").read_bytes()
    assert main(["evaluate", "--model", str(model_dir), "--data", str(other), "--no-plots"]) == 2
    err = _one_line(capsys)
    assert f"holds the evaluation on {first}" in err and "--out" in err
    assert (model_dir / "results.json").read_bytes() == before
    out = tmp_path / "eval_rec2"
    assert main(["evaluate", "--model", str(model_dir), "--data", str(other), "--out", str(out), "--no-plots"]) == 0
    assert json.loads((out / "results.json").read_text())["data"] == str(other)
    assert main(["evaluate", "--model", str(model_dir), "--data", str(first), "--no-plots"]) == 0
