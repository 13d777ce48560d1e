"""The plant layer (tmskills.learn.plant_layer): the plan's joint speeds, the fit, the estimator
applying it, and `tmskills finetune --adapt scale|coulomb|speed|lag` writing a run evaluate scores."""

import json

import mujoco
import numpy as np
import pytest
import torch
from synthetic_record import make_record_frame, record_ids, save_record, train_tiny_model

from tmskills import schema
from tmskills.cli import main
from tmskills.errors import UserError
from tmskills.learn import EnergyEstimator
from tmskills.learn import evaluate as ev
from tmskills.learn.checkpoint import load_checkpoint
from tmskills.learn.features import frame_arrays
from tmskills.learn.finetune import FinetuneConfig, finetune, fit_plant_layer
from tmskills.learn.metrics import mape_active_pct
from tmskills.learn.plant_layer import (
    FORMS,
    LAG_STEP_S,
    PlantLayer,
    _ik_cell,
    fit_layer,
    nnls,
    plan_joint_velocity,
    tracking_kernel,
)

torch.set_num_threads(2)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return train_tiny_model(tmp_path_factory.mktemp("base"))


def _skills(frame, estimator):
    """The frame's skills as fit_layer takes them, with the estimator's (network) power."""
    arrays = frame_arrays(frame, estimator.static_inputs, with_label=True)
    power = estimator._predict(arrays, 32)
    return [
        {
            "skill_id": a.skill_id,
            "time_s": a.time_s,
            "power_w": a.power_w.astype(float),
            "p_tcn": p,
            "position_m": a.position_m,
            "quat": a.quat,
            "twist": a.twist,
        }
        for a, p in zip(arrays, power)
    ]


def test_the_plans_joint_speeds_move_the_pad_along_the_plan():
    """Forward kinematics of the integrated joint velocities puts the TCP on the planned path
    (within 0.1 mm), and a pad at rest gives zero speeds."""
    frame = make_record_frame(1, n_steps=200)
    pos = frame[list(schema.DESIRED_POSITION)].to_numpy()
    quat = frame[list(schema.DESIRED_QUAT)].to_numpy()
    t = frame["t_s"].to_numpy()
    qdot = plan_joint_velocity(pos, quat, t)
    assert qdot.shape == (200, 7) and np.abs(qdot).max() > 0.01
    cell = _ik_cell()
    data = mujoco.MjData(cell.model)
    from tmskills.cell.ik import solve_ik

    q = solve_ik(cell, pos[0], quat[0])[0]
    for k in range(1, 200):
        q = q + qdot[k] * (t[k] - t[k - 1])
        if k % 50 == 0 or k == 199:
            data.qpos[:7] = q
            mujoco.mj_kinematics(cell.model, data)
            assert np.linalg.norm(data.site_xpos[cell.tcp_site] - pos[k]) < 1e-4, k
    with pytest.raises(UserError, match="out of the Panda's reach"):
        plan_joint_velocity(pos + [2.0, 0.0, 0.0], quat, t)
    still = plan_joint_velocity(np.repeat(pos[:1], 20, 0), np.repeat(quat[:1], 20, 0), t[:20])
    assert np.abs(still).max() < 1e-4


def test_nnls_solves_a_problem_with_a_known_answer():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (200, 5))
    x = np.array([1.3, 0.0, 0.7, 0.0, 2.0])
    assert np.allclose(nnls(a, a @ x), x, atol=1e-10)
    # An unconstrained answer with a negative part: the constrained one has it at zero.
    b = a @ np.array([1.0, -0.5, 0.0, 0.0, 0.0])
    got = nnls(a, b)
    assert (got >= 0).all() and got[1] == 0.0
    assert np.linalg.norm(a @ got - b) <= np.linalg.norm(a @ np.clip(np.linalg.lstsq(a, b)[0], 0, None) - b) + 1e-12


def test_the_coulomb_layer_recovers_known_coefficients(base):
    """Labels made as 1.3 P_tcn + sum_j c_j |qdot_j| of the plan: the fit finds a and c."""
    est = EnergyEstimator.load(base / "model.pt")
    frame = make_record_frame(6, n_steps=150)
    c = np.array([0.0, 0.4, 0.0, 0.25, 0.0, 0.1, 0.0])
    skills = _skills(frame, est)
    for s in skills:
        s["power_w"] = 1.3 * s["p_tcn"] + np.abs(plan_joint_velocity(s["position_m"], s["quat"], s["time_s"])) @ c
    layer = fit_layer("coulomb", skills)
    assert np.allclose(layer.coef, [1.3, *c], atol=1e-6), layer.coef
    assert layer.skills == tuple(s["skill_id"] for s in skills)
    # The scale alone cannot: one factor, the ratio of the energies.
    scale = fit_layer("scale", skills)
    true = sum(np.sum(s["power_w"][1:] * np.diff(s["time_s"])) for s in skills)
    pred = sum(np.sum(s["p_tcn"][1:] * np.diff(s["time_s"])) for s in skills)
    assert scale.coef == (pytest.approx(true / pred, rel=1e-12),) and scale.coef[0] > 1.3


def test_a_layer_is_refused_for_skills_that_draw_nothing_and_for_bad_coefficients(base):
    est = EnergyEstimator.load(base / "model.pt")
    skills = _skills(make_record_frame(2, n_steps=60), est)
    skills[1]["power_w"] = np.zeros_like(skills[1]["power_w"])
    with pytest.raises(UserError, match="drew 0 J: a plant layer fits on skills that draw energy"):
        fit_layer("scale", skills)
    with pytest.raises(UserError, match="non-negative"):
        PlantLayer("scale", (-1.0,))
    with pytest.raises(UserError, match="form must be one of"):
        PlantLayer("viscous", (1.0,))


def test_an_estimator_carries_its_layer_and_one_without_predicts_as_before(base, tmp_path):
    est = EnergyEstimator.load(base / "model.pt")
    frame = make_record_frame(4, n_steps=120)
    before = est.predict_power_frame(frame).to_numpy()
    tuned = fit_plant_layer(est, frame, "speed")
    assert tuned.plant_layer.form == "speed" and est.plant_layer is None
    tuned.save(tmp_path / "model.pt")
    again = EnergyEstimator.load(tmp_path / "model.pt")
    assert again.info["plant_layer"] == tuned.info["plant_layer"]
    after = again.predict_power_frame(frame).to_numpy()
    a, b = again.plant_layer.coef
    speed = np.linalg.norm(frame[["vd_x", "vd_y", "vd_z"]].to_numpy(), axis=1)
    assert np.allclose(after, a * before + b * speed, rtol=0, atol=1e-12)
    assert est.predict_power_frame(frame).to_numpy().tobytes() == before.tobytes()
    # A layer fitted on a model that has one replaces it (fitted on the network's own power).
    twice = fit_plant_layer(again, frame, "speed")
    assert twice.plant_layer.coef == pytest.approx(again.plant_layer.coef, rel=1e-9)
    # Fine-tuning the weights drops it: it was fitted on the old weights' power.
    tuned_weights = finetune(again, frame, FinetuneConfig(epochs=1))
    assert tuned_weights.plant_layer is None and "plant_layer" not in tuned_weights.info


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_finetune_adapt_lag_is_the_default_and_evaluate_scores_its_run(base, tmp_path, capsys):
    """A plant drawing 1.5x the base model's power, in step with it: the default layer (lag)
    fits no delay and no lag, so it is the fitted skills' energy ratio (1.5) alone, the weights
    are the base's, and evaluate scores the test runs with it (33 % off before, exact after)."""
    frame = make_record_frame()
    frame["power_w"] = 1.5 * EnergyEstimator.load(base / "model.pt").predict_power_frame(frame).to_numpy()
    data = save_record(frame, tmp_path / "rec")
    out = tmp_path / "ft"
    assert main(["finetune", "--model", str(base), "--data", str(data), "--skills", "4", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "fitted a plant layer (lag: p_tcn " in printed and "on 4 of 6 'train' skills" in printed
    assert "val MAPE_sum" in printed
    assert sorted(p.name for p in out.iterdir()) == ["model.pt"]
    ckpt, start = load_checkpoint(out / "model.pt"), load_checkpoint(base / "model.pt")
    assert all(torch.equal(v, start["state_dict"][k]) for k, v in ckpt["state_dict"].items())
    used = ckpt["finetune"]["skills"]
    assert ckpt["finetune"]["adapt"] == "lag" and len(used) == 4 and set(used) <= set(record_ids(frame, "train"))
    est = EnergyEstimator.load(base / "model.pt")
    fitted = ev.per_skill(est, frame[frame["skill_id"].isin(used)])
    scale = fitted["energy_true_j"].sum() / fitted["energy_pred_j"].sum()
    assert ckpt["plant_layer"]["coef"] == [pytest.approx(scale, rel=1e-6)] and scale == pytest.approx(1.5, rel=1e-6)
    assert ckpt["plant_layer"]["delay_s"] == 0 and ckpt["plant_layer"]["tau_s"] == 0
    test = frame[frame["split"] == "test"]
    before = ev.per_skill(est, test)["mape_sum"].mean()
    after = ev.per_skill(EnergyEstimator.load(out / "model.pt"), test)["mape_sum"].mean()
    assert before == pytest.approx(100 / 3, rel=1e-4) and after < 1e-3, (before, after)
    assert main(["evaluate", "--model", str(out), "--data", str(data), "--no-plots", "--json"]) == 0
    scored = json.loads(capsys.readouterr().out)["robot-test"]
    assert scored["n_skills"] == 3 and scored["model"]["mape_sum"]["mean"] == pytest.approx(after, rel=1e-9)
    # --adapt coulomb: the same run layout, eight coefficients.
    assert (
        main(
            ["finetune", "--model", str(base), "--data", str(data), "--adapt", "coulomb", "--out", str(tmp_path / "c")]
        )
        == 0
    )
    assert len(load_checkpoint(tmp_path / "c" / "model.pt")["plant_layer"]["coef"]) == 8


def test_finetune_layer_bad_input_is_one_line_and_writes_nothing(base, tmp_path, capsys):
    frame = make_record_frame(8)
    frame.loc[frame["split"] == "train", "power_w"] = 0.0  # skills that draw nothing
    data = save_record(frame, tmp_path / "rec")
    out = tmp_path / "ft"
    assert main(["finetune", "--model", str(base), "--data", str(data), "--skills", "9", "--out", str(out)]) == 2
    assert "--skills 9: --data" in _one_line(capsys)
    assert main(["finetune", "--model", str(base), "--data", str(data), "--out", str(out)]) == 2
    assert "drew 0 J: a plant layer fits on skills that draw energy" in _one_line(capsys)
    assert not out.exists() or not any(out.iterdir())
    # --epochs with a layer: the layer is fitted, a note says the flag is not used.
    ok = save_record(make_record_frame(8), tmp_path / "ok")
    assert main(["finetune", "--model", str(base), "--data", str(ok), "--epochs", "3", "--out", str(out)]) == 0
    assert "--epochs set the gradient steps of --adapt decoder|all" in capsys.readouterr().err


def test_the_tracking_kernel_is_a_causal_delay_and_a_first_order_lag():
    """A step through the kernel: held until the delay, then 1 - exp(-t / tau); unit gain."""
    dt, n = 0.01, 400
    step = np.r_[np.zeros(50), np.ones(n - 50)]
    out = tracking_kernel(step, 0.2, 0.1, dt)
    assert np.array_equal(out[:70], np.zeros(70))  # 0.5 s step + 0.2 s delay
    k = np.arange(70, n) - 69  # steps since the delayed step reached the lag
    assert np.allclose(out[70:], 1 - np.exp(-k * dt / 0.1), atol=1e-12)
    assert np.array_equal(tracking_kernel(step, 0.0, 0.0, dt), step)
    rows = np.stack([step, 2 * step])
    assert np.allclose(tracking_kernel(rows, 0.2, 0.1, dt), np.stack([out, 2 * out]), atol=1e-15)


def test_the_lag_layer_recovers_a_known_delay_and_lag_and_beats_the_scale(base):
    """Labels made as 1.3 h_{d,tau} * P_tcn (d 0.2 s, tau 0.1 s): the fit finds d and tau within
    the grid step, and on skills it was not fitted on it predicts the per-step power far
    better than one scale (which fits the energy alone)."""
    est = EnergyEstimator.load(base / "model.pt")
    skills = _skills(make_record_frame(12, n_steps=200), est)
    for s in skills:
        s["power_w"] = 1.3 * tracking_kernel(s["p_tcn"], 0.2, 0.1, 0.01)
    fit, held = skills[:4], skills[4:]
    layer = fit_layer("lag", fit)
    assert abs(layer.delay_s - 0.2) <= LAG_STEP_S and abs(layer.tau_s - 0.1) <= LAG_STEP_S, layer
    assert layer.coef[0] == pytest.approx(1.3, rel=0.05) and layer.skills == tuple(s["skill_id"] for s in fit)
    scale = fit_layer("scale", fit)

    def working_step_mape(lay):
        return np.mean([mape_active_pct(lay.apply(s["p_tcn"], time_s=s["time_s"]), s["power_w"]) for s in held])

    lagged, scaled = working_step_mape(layer), working_step_mape(scale)
    assert lagged < 0.2 * scaled, (lagged, scaled)
    # Power without a lag: the grid's first point, d = tau = 0, which is the scale.
    for s in skills:
        s["power_w"] = 1.3 * s["p_tcn"]
    plain = fit_layer("lag", fit)
    assert (plain.delay_s, plain.tau_s) == (0.0, 0.0) and plain.coef == pytest.approx(fit_layer("scale", fit).coef)


def test_a_lag_layer_survives_the_checkpoint_and_the_cli_lists_every_form(base, tmp_path, capsys):
    from tmskills.commands import finetune as finetune_command

    assert tuple(FORMS) == finetune_command.LAYERS  # the parser's choices are every form
    est = EnergyEstimator.load(base / "model.pt")
    frame = make_record_frame(4, n_steps=120)
    before = est.predict_power_frame(frame)
    tuned = fit_plant_layer(est, frame, "lag")
    assert not tuned.plant_layer.needs_plan  # the network's power and the sample times only
    tuned.save(tmp_path / "model.pt")
    stored = load_checkpoint(tmp_path / "model.pt")["plant_layer"]
    assert set(stored) == {"form", "terms", "coef", "skills", "delay_s", "tau_s"} and stored["form"] == "lag"
    again = EnergyEstimator.load(tmp_path / "model.pt")
    assert again.plant_layer == tuned.plant_layer
    layer, after = again.plant_layer, again.predict_power_frame(frame)
    for _, rows in frame.groupby("skill_id", sort=False):
        want = layer.coef[0] * tracking_kernel(before[rows.index].to_numpy(), layer.delay_s, layer.tau_s, 0.01)
        assert np.allclose(after[rows.index].to_numpy(), want, rtol=0, atol=1e-12)
    # The CLI fits it, says the kernel, and evaluate scores the run.
    frame = make_record_frame()
    data = save_record(frame, tmp_path / "rec")
    out = tmp_path / "lag"
    assert main(["finetune", "--model", str(base), "--data", str(data), "--adapt", "lag", "--out", str(out)]) == 0
    assert "fitted a plant layer (lag: p_tcn " in capsys.readouterr().out
    ckpt = load_checkpoint(out / "model.pt")
    assert ckpt["finetune"]["adapt"] == "lag" and ckpt["plant_layer"]["form"] == "lag"
    assert main(["evaluate", "--model", str(out), "--data", str(data), "--no-plots", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["robot-test"]["n_skills"] == 3


def test_a_bad_lag_layer_is_one_line(base, tmp_path, capsys):
    with pytest.raises(UserError, match="delay_s must be finite and within 0..10 s"):
        PlantLayer("lag", (1.0,), delay_s=-0.1)
    with pytest.raises(UserError, match="tau_s must be finite"):
        PlantLayer("lag", (1.0,), tau_s=float("nan"))
    with pytest.raises(UserError, match="'scale' has no tracking kernel"):
        PlantLayer("scale", (1.0,), delay_s=0.2)
    with pytest.raises(UserError, match="malformed"):
        PlantLayer.from_dict({"form": "lag", "coef": [1.0], "delay_s": "soon"})
    with pytest.raises(UserError, match="needs the skill's sample times"):
        PlantLayer("lag", (1.0,), delay_s=0.1).apply(np.ones(10))
    est = EnergyEstimator.load(base / "model.pt")
    skills = _skills(make_record_frame(2, n_steps=60), est)
    skills[0]["power_w"] = np.zeros_like(skills[0]["power_w"])
    with pytest.raises(UserError, match="drew 0 J: a plant layer fits on skills that draw energy"):
        fit_layer("lag", skills)
    # A checkpoint whose stored kernel is out of range: evaluate refuses it in one line.
    tuned = fit_plant_layer(est, make_record_frame(4, n_steps=120), "lag")
    tuned.info["plant_layer"]["tau_s"] = 1e6
    tuned.save(tmp_path / "model.pt")
    data = save_record(make_record_frame(), tmp_path / "rec")
    assert main(["evaluate", "--model", str(tmp_path), "--data", str(data), "--no-plots", "--json"]) == 2
    assert "tau_s must be finite and within 0..10 s" in _one_line(capsys)
