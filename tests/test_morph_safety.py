"""The contact watch and halt, the harder contact-loss surfaces, the calibrated margin."""

import json
import re

import numpy as np
import pytest
import torch
from synthetic_data import make_frame

from tmskills import cli
from tmskills.cell.scene import build_cell
from tmskills.cell.surfaces import get_surface
from tmskills.control import ContactWatch, ufic
from tmskills.envs.wiping import WipingEnv
from tmskills.errors import UserError
from tmskills.execute import execute_skill
from tmskills.learn import EnergyEstimator
from tmskills.learn.checkpoint import load_checkpoint, save_checkpoint
from tmskills.learn.model import ModelConfig, PowerNet
from tmskills.learn.scaling import Scaler
from tmskills.limits import PHYSICS_TICK_S
from tmskills.morph import EnergySchedule
from tmskills.morph import calibration as cal
from tmskills.morph import experiments as ex
from tmskills.skills.planner import line_across_centre

LINE_M = 0.12  # a short line across the centre: crosses the drop-off's edge (y = 0) mid-wipe


@pytest.fixture(scope="module")
def stub_predictor():
    """A stand-in for the TCN: a normal wipe's recorded power, stretched to any skill's length."""
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    power = execute_skill(WipingEnv("planar", 0.4), skill, tank_energy_j=200.0).power_w.copy()

    def predict_power(s):
        return np.interp(np.linspace(0, 1, len(s)), np.linspace(0, 1, len(power)), power)

    return predict_power


# ----------------------------------------------------------------------------- the halt
def test_halt_shuts_the_valve_for_good_and_the_tank_keeps_its_energy():
    # Physical fact: halted, the controller pays nothing and commands nothing, whatever is
    # injected (it is stored); gravity compensation and the passive damping hold the resting
    # arm in place; the force integral is reset and stays so.
    env = WipingEnv("planar", 0.4)
    env.reset(seed=0, options={"tank_energy_j": 1.0})
    for _ in range(50):
        _, _, _, _, info = env.step(np.zeros(8))
    tank_j = info["tank_energy"]
    env.unwrapped.halt()
    z0 = env.data.site_xpos[env.cell.tcp_site, 2]
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([0, 0.002, 0, 0, 0, 0, 0, 0.01]))
        assert info["halted"] and not info["valve"] and info["energy_drawn"] == 0.0
        assert np.array_equal(env.controller.last_wrench, np.zeros(6))
    assert info["tank_energy"] == pytest.approx(tank_j + 30 * 0.01, abs=1e-12)
    assert info["halted_at_s"] == pytest.approx(0.51)
    assert env.controller.state[0] == 0.0  # the force integral
    assert abs(env.data.site_xpos[env.cell.tcp_site, 2] - z0) < 2e-3
    env.reset(seed=0)
    assert not env.controller.halted  # only a reset lifts it


def test_an_armed_watch_that_never_fires_leaves_the_rollout_bit_for_bit(stub_predictor):
    # Physical fact: the watch only reads; until it halts, the control law is unchanged.
    skill = ex.tracking_skill(0, 1.5)
    env = WipingEnv("curved", 0.4, record_ticks=True)
    schedule = EnergySchedule.from_power(stub_predictor(skill), skill.dt_s)
    watched = execute_skill(env, skill, tank_energy_j=schedule.epsilon_j, injection=schedule)
    plain = execute_skill(env, skill, tank_energy_j=schedule.epsilon_j, injection=schedule, contact_watch=None)
    assert watched.halted_at_s is None and not watched.ticks.halted.any()  # no false stop
    for name in ("pos", "wrench", "power_w", "tank_energy_j", "energy_injected_j"):
        assert np.array_equal(getattr(watched, name), getattr(plain, name)), name


def test_the_watch_stops_the_fall_off_the_edge_within_millimetres(stub_predictor):
    # Physical fact: off the edge the force vanishes and the force loop pushes the pad into the
    # void; the watch sees both within ~15 ms and halts, and the passive damping brakes the arm
    # before it has fallen a millimetre. Without it the same schedule lets the arm sink on.
    skill = ex.contact_loss_skill(0, LINE_M)
    env = WipingEnv("planar_dropoff", 0.4, record_ticks=True)
    plane = env.surface.center_m[2]
    rows = {}
    for name, watch in (("watch", ContactWatch()), ("none", None)):
        schedule = EnergySchedule.from_power(stub_predictor(skill), skill.dt_s, contact_watch=watch)
        trace = execute_skill(env, skill, tank_energy_j=schedule.epsilon_j, injection=schedule)
        rows[name] = ex.contact_loss_metrics(trace, plane)
        rows[name]["injected_after_halt"] = (
            trace.energy_injected_j[np.searchsorted(trace.time_s, trace.halted_at_s) + 1 :].sum()
            if trace.halted_at_s is not None
            else None
        )
    watched, unwatched = rows["watch"], rows["none"]
    assert watched["halted"] and watched["lost_at_s"] is not None
    assert 0 <= watched["halt_after_loss_ms"] <= 30
    assert watched["fall_beyond_cm"] < 0.2 and not watched["hit"]
    assert watched["injected_after_halt"] == 0.0  # stops injecting
    assert abs(watched["descent_at_end_cm_s"]) < 0.05  # and the arm stays where it stopped
    assert not unwatched["halted"] and unwatched["fall_beyond_cm"] > 2.0


@pytest.mark.parametrize("surface", ["planar_hole", "planar_sinking"])
def test_the_watch_halts_over_a_hole_and_on_a_surface_that_moves_away(stub_predictor, surface):
    skill = ex.hole_skill(0) if surface == "planar_hole" else ex.contact_loss_skill(0, 0.2)
    env = WipingEnv(surface, 0.4, record_ticks=True)
    schedule = EnergySchedule.from_power(stub_predictor(skill), skill.dt_s)
    trace = execute_skill(env, skill, tank_energy_j=schedule.epsilon_j, injection=schedule)
    m = ex.contact_loss_metrics(trace, env.surface.center_m[2])
    assert m["halted"] and m["fall_beyond_cm"] < 0.3 and not m["hit"] and trace.fault is None


def test_watch_latency_is_counted_in_ticks():
    env = WipingEnv("planar", 0.4, record_ticks=True)
    skill = line_across_centre("planar", 5.0, 0.05, LINE_M)
    for latency in (0, 7):
        watch = ContactWatch(latency_ticks=latency)
        env.reset(options={"skill": skill, "tank_energy_j": 1.0, "contact_watch": watch})
        for _ in range(90):  # past the approach and the force ramp: armed
            env.step(np.zeros(8))
        env.controller.params[ufic.P_WATCH_FORCE] = 10.0  # threshold 10 f_d: the rule holds ...
        env.controller.params[ufic.P_WATCH_SPEED] = -1.0  # ... whatever the speed
        env.step(np.zeros(8))
        halted = np.flatnonzero(env.last_ticks.halted)
        assert halted[0] == watch.ticks - 1 + latency


def test_the_watch_margins_are_read_from_the_rule_that_ran():
    # Physical fact: the margins measure the compiled watch itself. Its record holds the
    # first-order filter of the force it read, arms once the ramp is done and the filtered
    # force has reached arm_fraction f_d, and the halt comes on the tick the rule has held
    # for `ticks` ticks; watch_margins reports exactly those filtered values.
    watch = ContactWatch()
    env = WipingEnv("planar_dropoff", 0.4, record_ticks=True)
    trace = execute_skill(env, ex.contact_loss_skill(0, LINE_M), tank_energy_j=200.0, contact_watch=watch)
    tk, f_d, gains = trace.ticks, trace.force_d_n, env.controller.gains
    a = PHYSICS_TICK_S / watch.filter_s
    filtered, y = [], 0.0
    for f in tk.force_n.tolist():
        y += a * (f - y)
        filtered.append(y)
    halt = int(np.flatnonzero(tk.halted)[0])
    assert np.array_equal(tk.watch_force_n[: halt + 1], filtered[: halt + 1])
    touched = int(np.flatnonzero(tk.force_n > gains.contact_force_n)[0])
    ramp_done = touched + round(gains.force_ramp_s / PHYSICS_TICK_S)
    armed = int(np.flatnonzero(tk.watch_armed)[0])
    reached = np.flatnonzero(tk.watch_force_n[ramp_done:] >= watch.arm_fraction * f_d)
    assert armed == ramp_done + int(reached[0])
    rule = (tk.watch_force_n < watch.force_fraction * f_d) & (tk.watch_speed_m_s > watch.speed_m_s)
    assert rule[halt - watch.ticks + 1 : halt + 1].all() and not rule[halt - watch.ticks]
    margins = ex.watch_margins(trace, watch)
    assert margins["min_force_ratio"] == tk.watch_force_n[armed:halt].min() / f_d
    assert margins["longest_rule_ticks"] == watch.ticks - 1  # the last one is the halt's tick
    unwatched = execute_skill(env, ex.contact_loss_skill(0, LINE_M), tank_energy_j=200.0, contact_watch=None)
    assert not unwatched.ticks.watch_armed.any()  # no watch ran: no margins
    assert ex.watch_margins(unwatched, watch)["min_force_ratio"] is None


def test_contact_watch_refuses_nonsense():
    for bad in (
        {"force_fraction": 0.0},
        {"force_fraction": 0.9},
        {"ticks": 0},
        {"ticks": 1.5},
        {"speed_m_s": float("nan")},
        {"latency_ticks": -1},
    ):
        with pytest.raises(ValueError):
            ContactWatch(**bad)
    env = WipingEnv("planar", 0.4)
    with pytest.raises(TypeError, match="ContactWatch"):
        env.reset(options={"contact_watch": 0.3})


# ----------------------------------------------------------------------------- the surfaces
def test_the_hole_and_the_drops_are_surfaces_as_data():
    hole = get_surface("planar_hole")
    assert hole.covers(0.0, -0.05) and not hole.covers(0.0, 0.04) and hole.covers(0.0, 0.1)
    assert hole.covers(0.12, 0.04)  # beside the hole
    cell = build_cell(hole)
    assert len(cell.surface_geoms) == 4  # before, after, left and right of it
    assert get_surface("planar_dropoff").board_drop_m == 0.12  # the paper's, unchanged
    assert get_surface("planar_dropoff_5cm").board_drop_m == 0.05
    assert get_surface("planar_dropoff_30cm").board_drop_m == 0.30
    drop = get_surface("planar_sinking").drop
    assert drop.offset_m(drop.at_s) == 0.0 and drop.offset_m(drop.at_s + 1.0) == drop.depth_m


def test_the_sinking_surface_is_lowered_at_its_time_and_put_back_by_reset():
    env = WipingEnv("planar_sinking", 0.4)
    s = env.surface
    geom = env.model.geom("surface").id
    env.reset(seed=0, options={"tank_energy_j": 1.0})
    top = env.data.geom_xpos[geom, 2]
    for _ in range(int(round((s.drop.at_s + s.drop.duration_s) / 0.01)) + 2):
        env.step(np.zeros(8))
    assert env.data.geom_xpos[geom, 2] == pytest.approx(top - s.drop.depth_m, abs=1e-9)
    env.reset(seed=0)
    assert env.data.geom_xpos[geom, 2] == pytest.approx(top, abs=1e-9)


def test_the_long_line_goes_on_three_seconds_past_the_edge():
    for seed in range(4):
        assert ex.after_edge_s(ex.long_line_skill(seed)) >= ex.LONG_AFTER_EDGE_S


# ----------------------------------------------------------------------------- injection bound
def test_injected_energy_never_exceeds_the_documented_bound(stub_predictor):
    # Before each step: 0 <= inject_k <= max(0, bound_j(k) - E_k) (so the tank after it holds at
    # most max(E_k, bound_j(k))); nothing once halted -- here with a calibrated margin, on the edge.
    skill = ex.contact_loss_skill(0, LINE_M)
    c = cal.Calibration(0.95, 1.2, tuple(np.linspace(0.9, 1.2, 40)))
    schedule = EnergySchedule.from_power(stub_predictor(skill), skill.dt_s, calibration=c)
    assert schedule.margin == pytest.approx(0.2)
    trace = execute_skill(WipingEnv("planar_dropoff", 0.4), skill, schedule)
    k = np.arange(1, trace.steps)
    inject, tank = trace.energy_injected_j[k], trace.tank_energy_j[k - 1]
    bound = np.array([schedule.bound_j(i) for i in k])
    halted = k - 1 >= np.searchsorted(trace.time_s, trace.halted_at_s)  # step k - 1 ended halted
    assert np.all(inject >= 0.0) and np.all(inject <= np.maximum(0.0, bound - tank) + 1e-12)
    assert halted.any() and np.all(inject[halted] == 0.0)
    assert schedule.refill_steps > 0 and schedule.refilled_j > 0.0


# ----------------------------------------------------------------------------- calibration
class _Scaled:
    """A stand-in estimator whose prediction is the label times a per-skill factor."""

    def __init__(self, factors):
        self.factors, self.static_inputs, self.info = factors, ("f_d_n",), {}

    def predict_power_frame(self, df):
        return df["power_w"] * df["skill_id"].map(self.factors).astype(float)


def test_split_conformal_bound_is_the_right_order_statistic_and_reads_no_test_split():
    frame = make_frame(60, 120, splits=("val", "val", "test"))
    ids = sorted(frame["skill_id"].unique())
    factors = {i: 1.0 / (1.0 + 0.01 * k) for k, i in enumerate(ids)}  # ratio_i = 1 + 0.01 k
    frame.loc[frame["split"] == "test", "power_w"] = np.nan  # test is never read
    c = cal.calibrate(_Scaled(factors), frame, 0.9)
    scores = np.sort(
        [1 + 0.01 * k for k, i in enumerate(ids) if frame.loc[frame["skill_id"] == i, "split"].iloc[0] == "val"]
    )
    n = len(scores)
    assert c.n_skills == n == 40
    assert c.ratio_bound == pytest.approx(scores[int(np.ceil((n + 1) * 0.9)) - 1])
    assert c.margin == pytest.approx(c.ratio_bound - 1.0)
    assert c.at_level(0.5).ratio_bound < c.ratio_bound
    with pytest.raises(UserError, match="cannot certify"):
        cal.conformal_bound(scores[:10], 0.95)
    # Training-conditional: with n = 87 at 95 %, P(coverage < 95 %) is 0.18 for k = 85 and
    # 0.064 for k = 86, so 90 % confidence needs the 86th smallest score.
    many = np.arange(87, dtype=float)
    assert cal.conformal_bound(many, 0.95) == 83.0  # k = ceil(88 * 0.95) = 84
    assert cal.conformal_bound(many, 0.95, confidence=0.9) == 85.0


def _estimator():
    torch.manual_seed(0)
    scaler = Scaler([0.0] * 12, [1.0] * 12, [5.0], [2.0], 1.1, 0.05)
    return EnergyEstimator(PowerNet(ModelConfig(n_static=1)), scaler, ("f_d_n",))


def test_calibration_round_trips_through_the_checkpoint_and_belongs_to_its_weights(tmp_path):
    path = tmp_path / "model.pt"
    _estimator().save(path)
    assert cal.load_calibration(path) is None
    c = cal.Calibration(
        0.95, 1.0745, tuple(np.linspace(0.9, 1.1, 30)), frictions=(0.4,), surfaces=("curved",), manifest_hash="abc"
    )
    before = load_checkpoint(path)
    cal.save_calibration(path, c)
    assert cal.load_calibration(path) == c
    after = load_checkpoint(path)
    assert set(after) == set(before) | {"calibration"}
    assert all(torch.equal(after["state_dict"][k], v) for k, v in before["state_dict"].items())
    after["state_dict"] = {k: v + 1.0 for k, v in after["state_dict"].items()}  # "retrained"
    save_checkpoint(path, after)
    with pytest.raises(UserError, match="other weights"):
        cal.load_calibration(path)


def test_margin_auto_without_a_calibration_is_a_clear_error(tmp_path, capsys):
    _estimator().save(tmp_path / "model.pt")
    assert cli.main(["safety", "--model", str(tmp_path), "--margin", "auto"]) == 2
    err = capsys.readouterr().err
    assert "no calibration" in err and "tmskills calibrate" in err and "Traceback" not in err


def test_calibrate_command_writes_the_bound_into_the_checkpoint(monkeypatch, tmp_path, capsys):
    import tmskills.data as data

    _estimator().save(tmp_path / "model.pt")
    frame = make_frame(60, 120, splits=("val", "val", "test")).assign(surface="curved", friction=0.4)
    monkeypatch.setattr(data, "load_dataset", lambda path, splits=None: frame[frame["split"].isin(splits)])
    monkeypatch.setattr(data, "manifest_of", lambda path: {"config_hash": "cafe"})
    monkeypatch.setattr(
        EnergyEstimator, "predict_power_frame", lambda self, df: df["power_w"] / 1.05
    )  # ratio 1.05 on every skill
    assert cli.main(["calibrate", "--model", str(tmp_path), "--data", "somewhere", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["test_n_skills"] == 20 and out["test_coverage"] == 1.0  # reported, not fitted on
    c = cal.load_calibration(tmp_path / "model.pt")
    assert c.n_skills == 40 and c.ratio_bound == pytest.approx(1.05) and c.manifest_hash == "cafe"
    assert cli.main(["calibrate", "--model", str(tmp_path), "--data", "x", "--level", "1.5"]) == 2


# A calibration stored in a checkpoint (its checksum rewritten to fit): edit -> the words.
BAD_CALIBRATIONS = {
    "a bound of 1e308": (lambda c: c.update(ratio_bound=1e308), "beyond the sane 11 x"),
    "a NaN bound": (lambda c: c.update(ratio_bound=float("nan")), "beyond the sane"),
    "a level of the wrong type": (lambda c: c.update(level="high"), "calibration level must be a number"),
    "the scores missing": (lambda c: c.pop("scores"), r"lacks \['scores'\]"),
    "a score that is no number": (lambda c: c.update(scores=[1.0, "x"]), r"scores\[1\]"),
    "a level of 1.5": (lambda c: c.update(level=1.5), "level"),
}


@pytest.mark.parametrize("case", list(BAD_CALIBRATIONS))
def test_safety_refuses_a_broken_stored_calibration_in_one_line(tmp_path, capsys, case):
    path = tmp_path / "model.pt"
    _estimator().save(path)
    cal.save_calibration(path, cal.Calibration(0.95, 1.05, tuple(np.linspace(0.9, 1.1, 30))))
    ckpt = load_checkpoint(path)
    edit, words = BAD_CALIBRATIONS[case]
    edit(ckpt["calibration"])
    save_checkpoint(path, ckpt)
    assert cli.main(["safety", "--model", str(tmp_path), "--seeds", "1", "--ordinary", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err
    assert re.search(words, err), err


@pytest.mark.parametrize("margin", ["1e308", "11", "inf", "-0.5"])
def test_a_fixed_margin_beyond_a_thousand_percent_is_refused(capsys, tmp_path, margin):
    _estimator().save(tmp_path / "model.pt")
    assert cli.main(["safety", "--model", str(tmp_path), "--margin", margin]) == 2
    assert "--margin must be a finite number in [0, 10]" in capsys.readouterr().err


def test_a_calibration_on_labels_no_model_predicts_is_refused_not_stored(monkeypatch, tmp_path, capsys):
    """Labels of 1e30 W (beyond any dataset's check) give a bound of 1e30: not a calibration."""
    import tmskills.data as data

    _estimator().save(tmp_path / "model.pt")
    frame = make_frame(60, 120, splits=("val", "val", "test")).assign(surface="curved", friction=0.4)
    monkeypatch.setattr(data, "load_dataset", lambda path, splits=None: frame[frame["split"].isin(splits)])
    monkeypatch.setattr(data, "manifest_of", lambda path: {"config_hash": "cafe"})
    monkeypatch.setattr(EnergyEstimator, "predict_power_frame", lambda self, df: df["power_w"] / 1e30)
    assert cli.main(["calibrate", "--model", str(tmp_path), "--data", "somewhere"]) == 2
    assert "beyond the sane" in capsys.readouterr().err
    assert cal.load_calibration(tmp_path / "model.pt") is None
