"""The estimator's network, features and preprocessing (tmskills.learn.model, features, scaling)."""

import numpy as np
import pytest
import torch
from synthetic_data import make_frame

from tmskills.learn.features import FEATURES, frame_arrays, static_inputs, trajectory_features
from tmskills.learn.model import KINDS, ModelConfig, PowerNet, receptive_field
from tmskills.learn.scaling import Scaler, log_shift, unlog_shift

torch.set_num_threads(2)


def _net(kind="tcn", **kw) -> PowerNet:
    torch.manual_seed(0)
    return PowerNet(ModelConfig(kind=kind, **kw)).eval()


def _inputs(batch=3, steps=200, n_static=1, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, steps, len(FEATURES), generator=g), torch.randn(batch, n_static, generator=g)


@pytest.mark.parametrize("kind", KINDS)
def test_one_power_value_per_time_step_for_any_length(kind):
    net = _net(kind, n_static=2)
    for steps in (1, 57, 1000):
        x, s = _inputs(steps=steps, n_static=2)
        with torch.no_grad():
            assert net(x, s).shape == (3, steps)


@pytest.mark.parametrize("kind", KINDS)
def test_prediction_is_causal_no_output_before_t_sees_input_at_t(kind):
    net, (x, s) = _net(kind), _inputs()
    t = 120
    x2 = x.clone()
    x2[:, t] += 1.0
    with torch.no_grad():
        y, y2 = net(x, s), net(x2, s)
    assert torch.equal(y[:, :t], y2[:, :t])
    assert (y[:, t] != y2[:, t]).all()


def test_paper_tcn_sees_43_steps_of_history():
    assert receptive_field(4, (1, 2, 4)) == 43 == _net().receptive_field


@pytest.mark.parametrize("kernel_size,dilations", [(4, (1, 2, 4)), (3, (1, 2)), (2, (1, 2, 4, 8))])
def test_receptive_field_function_matches_the_network(kernel_size, dilations):
    """An input at t - RF + 1 reaches output t; one at t - RF does not."""
    net = _net(kernel_size=kernel_size, dilations=dilations)
    rf = net.receptive_field
    assert rf == receptive_field(kernel_size, dilations)
    x, s = _inputs(steps=150)
    t = 140
    with torch.no_grad():
        y = net(x, s)
        for lag, reaches in ((rf - 1, True), (rf, False)):
            x2 = x.clone()
            x2[:, t - lag] += 1.0
            assert bool((net(x2, s)[:, t] != y[:, t]).all()) is reaches, lag


def test_an_impulse_at_t_moves_exactly_outputs_t_to_t_plus_rf_minus_1():
    net, (x, s) = _net(), _inputs(steps=150)
    t, rf = 30, receptive_field(4, (1, 2, 4))
    x2 = x.clone()
    x2[:, t] += 1.0
    with torch.no_grad():
        changed = (net(x2, s) != net(x, s)).all(dim=0)
    assert torch.equal(changed.nonzero().squeeze(1), torch.arange(t, t + rf))


@pytest.mark.parametrize("kind", KINDS)
def test_desired_force_changes_the_prediction_at_every_step(kind):
    net, (x, s) = _net(kind), _inputs()
    with torch.no_grad():
        assert (net(x, s) != net(x, s + 1.0)).all()


def test_features_do_not_depend_on_where_the_skill_is_performed():
    _, skills = make_frame(2, 80, return_skills=True)
    sk = skills[0]
    moved = trajectory_features(sk.position_m + [0.3, -0.2, 0.05], sk.quat, sk.twist)
    np.testing.assert_allclose(moved, trajectory_features(sk.position_m, sk.quat, sk.twist), atol=1e-6)
    assert np.all(moved[0, :3] == 0.0)  # relative to the start


def test_tool_axis_is_measured_from_the_start_frame():
    """At t = 0 the tool axis is the start frame's own n axis, whatever the surface."""
    _, skills = make_frame(1, 10, return_skills=True)
    f = trajectory_features(skills[0].position_m, skills[0].quat, skills[0].twist)
    np.testing.assert_allclose(f[0, 9:], [0.0, 0.0, 1.0], atol=1e-7)


def test_the_same_skill_on_a_tilted_surface_has_the_same_features():
    """Rotating a whole skill (a wipe on a 15 degree incline instead of a table) changes
    nothing the estimator sees: gravity is compensated outside the tank."""
    from tmskills.cell.geometry import mat_to_quat, quat_mul

    _, skills = make_frame(1, 60, return_skills=True)
    sk = skills[0]
    c, s_ = np.cos(np.deg2rad(15)), np.sin(np.deg2rad(15))
    tilt = np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]])
    q_tilt = mat_to_quat(tilt)
    quat = np.array([quat_mul(q_tilt, q) for q in sk.quat])
    twist = np.hstack([sk.twist[:, :3] @ tilt.T, sk.twist[:, 3:] @ tilt.T])
    tilted = trajectory_features(sk.position_m @ tilt.T, quat, twist)
    np.testing.assert_allclose(tilted, trajectory_features(sk.position_m, sk.quat, sk.twist), atol=1e-6)


def test_frame_and_skill_give_the_same_features_even_with_shuffled_rows():
    frame, skills = make_frame(3, 50, return_skills=True)
    arrays = frame_arrays(frame.sample(frac=1.0, random_state=0), static_inputs(True), with_label=True)
    by_id = {a.skill_id: a for a in arrays}
    for sk in skills:
        a = by_id[sk.meta["skill_id"]]
        np.testing.assert_array_equal(a.features, trajectory_features(sk.position_m, sk.quat, sk.twist))
        np.testing.assert_allclose(a.static, [sk.force_n, sk.meta["friction"]], rtol=1e-6)


def test_frame_without_a_needed_column_is_refused_by_name():
    with pytest.raises(ValueError, match="friction"):
        frame_arrays(make_frame(1, 10).drop(columns="friction"), static_inputs(True))


def test_log_shift_and_standardisation_round_trip_the_power_label():
    frame = make_frame(4, 100)
    power = np.concatenate([frame["power_w"].to_numpy(), [-0.1, 0.5, 0.0]])
    scaler = Scaler.fit(np.zeros((len(power), 12)), np.ones((len(power), 1)), power)
    encoded = scaler.encode(power)
    assert abs(encoded.mean()) < 1e-9 and abs(encoded.std() - 1.0) < 1e-9  # standardised
    np.testing.assert_allclose(scaler.decode(encoded), power, atol=1e-12)
    np.testing.assert_allclose(scaler.decode(scaler.encode(torch.tensor(power))).numpy(), power, atol=1e-12)
    np.testing.assert_allclose(log_shift(power), np.log(power + 3.0))
    np.testing.assert_allclose(unlog_shift(log_shift(power)), power, atol=1e-12)


def test_constant_inputs_are_centred_not_divided_by_zero():
    scaler = Scaler.fit(np.ones((10, 12)), np.full((10, 1), 5.0), np.linspace(0, 0.3, 10))
    assert np.all(np.isfinite(scaler.features(np.ones((3, 12)))))
    assert np.all(scaler.static(np.array([5.0])) == 0)


@pytest.mark.parametrize("kind", KINDS)
def test_folded_network_predicts_what_the_weight_normed_one_does_to_a_microwatt(kind):
    """Inference runs on ``folded()``: the same power (W) as the trained network, in float32."""
    from synthetic_data import make_skill

    from tmskills.learn import EnergyEstimator

    net = _net(kind)
    with torch.no_grad():  # move the weights off their initial norm, as training does
        for p in net.parameters():
            p.mul_(1.3)
    rng = np.random.default_rng(0)
    skills = [make_skill(rng, n, "circle", 5.0, 0.4, str(n)) for n in (300, 1000)]
    scaler = Scaler([0.0] * len(FEATURES), [0.05] * len(FEATURES), [5.0], [2.0], 1.1, 0.05)
    est = EnergyEstimator(net, scaler, ("f_d_n",))
    for skill, fast in zip(skills, est.predict_power(skills)):
        x = torch.from_numpy(scaler.features(trajectory_features(skill.position_m, skill.quat, skill.twist)))[None]
        with torch.no_grad():
            slow = scaler.decode(net(x, torch.zeros(1, 1)).double())[0].numpy()
        assert np.abs(fast - slow).max() < 1e-6


def test_folding_leaves_the_trained_network_and_its_copies_weight_normed():
    import copy

    net = _net()
    net.folded()
    twin = copy.deepcopy(net)
    for m in (net, twin):
        assert hasattr(m.encoder.network[0].conv1, "parametrizations")
        # weight norm's g and v per dilated convolution (6) instead of one weight
        assert len(list(m.parameters())) == len(list(m.folded().parameters())) + 6
