"""The robot back end against franky-sim on loopback: the simulation's controller over franky.

Skipped, saying why, where the [franka] extra (franky-control, franky-sim) is not installed.
Each run is real libfranka traffic to a simulated FR3 (tmskills.hardware.sim): ~2x slower than
real time on a loaded 2-core machine, so the skills here are a few seconds long.
"""

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("franky", reason="the [franka] extra is not installed (pip install -e '.[franka]')")
pytest.importorskip("franky_sim", reason="the [franka] extra is not installed (pip install -e '.[franka]')")

from tmskills.budget import ScalarBudget  # noqa: E402
from tmskills.control import ContactWatch, UficGains  # noqa: E402
from tmskills.data import load_dataset  # noqa: E402
from tmskills.execute import summarize  # noqa: E402
from tmskills.errors import UserError  # noqa: E402
from tmskills.hardware import kinematics, record, session, tick  # noqa: E402
from tmskills.hardware.sim import PAD_BELOW_EE_M, Box, SimulatedFranka  # noqa: E402
from tmskills.skill import Skill  # noqa: E402
from tmskills.skills.planner import line_across_centre  # noqa: E402


def _part(skill: Skill, seconds: float, *, lift_m: float = 0.0, force_n=None) -> Skill:
    n = int(round(seconds / skill.dt_s)) + 1
    pos = skill.position_m[:n].copy()
    pos[:, 2] += lift_m
    return Skill(time_s=skill.time_s[:n], position_m=pos, quat=skill.quat[:n], twist=skill.twist[:n],
                 force_n=skill.force_n if force_n is None else force_n,
                 contact_start_s=min(skill.contact_start_s, skill.time_s[n - 1]), meta=dict(skill.meta))


def _connect(sim):
    # franky-sim serves one client at a time: one Robot per simulator, for all its runs.
    return session.connect(sim.hostname, simulated=True, ee_offset_m=PAD_BELOW_EE_M)


def _run(sim, robot, skill, budget, **options):
    reach = session.plan(robot, skill)
    return session.execute(robot, skill, sim.force, budget, reach, speed_factor=0.5, pacer=sim, **options)


@pytest.fixture(scope="module")
def line():
    return line_across_centre("planar")  # 5 N, 5 cm/s, 20 cm across the box's centre


# The planar cell's box, cut at y = 0.03 m: the first 3 s of the line stay on it (the pad's rim
# ends at y = 0.028 m), the whole line runs off its edge. One simulator for every run: a second
# franky-sim server in the same process failed here ("Cannot infer tau_J_d" in its state).
EDGE_BOX = Box(centre_xy=(0.52, -0.085), half_size_xy=(0.2, 0.115))


@pytest.fixture(scope="module")
def on_box(line):
    """Four runs on one simulated robot over the box."""
    with SimulatedFranka(EDGE_BOX) as sim:
        robot = _connect(sim)
        wipe = _run(sim, robot, _part(line, 3.0), ScalarBudget(200.0, ContactWatch()))
        dry = _run(sim, robot, _part(line, 1.5), ScalarBudget(0.05, ContactWatch()))
        # In free space the tool axis is not force-controlled: give it the lateral stiffness.
        air = _run(sim, robot, _part(line, 1.0, lift_m=0.05, force_n=0.0), ScalarBudget(200.0),
                   gains=UficGains(stiffness_trans=(1000.0, 1000.0, 1000.0)))
        edge = _run(sim, robot, line, ScalarBudget(200.0, ContactWatch()))
        broken = _BrokenSensor(sim.force, after_ticks=700)
        fault = session.execute(robot, _part(line, 1.5), broken, ScalarBudget(200.0, ContactWatch()),
                                session.plan(robot, _part(line, 1.5)), speed_factor=0.5, pacer=sim)
        after_fault = session.plan(robot, _part(line, 1.0))   # the robot still answers
        state = robot.state
        rng = np.random.default_rng(0)
        kin_diffs = [kinematics.model_difference(robot.model, rng.uniform(Q_MIN, Q_MAX), state.F_T_EE,
                                                 state.EE_T_K) for _ in range(20)]
        with pytest.raises(UserError) as refused:
            kinematics.check_against_model(_ShiftedModel(robot.model, 0.002), state)
        assert sim.missed_commands == 0 and sim.error is None
    # The callback calls the specialisation the warm-up compiled, none compiled in the 1 kHz loop.
    assert len(tick.robot_tick.signatures) == 1, tick.robot_tick.signatures
    return {"wipe": wipe, "dry": dry, "air": air, "edge": edge, "fault": fault,
            "after_fault": after_fault, "kin_diffs": np.array(kin_diffs), "refused": str(refused.value)}


Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])  # Franka's
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])        # joint limits


class _ShiftedModel:
    """franky's model with its EE pose moved along x: an end effector our kinematics get wrong."""

    def __init__(self, model, dx_m):
        self.model, self.dx_m = model, dx_m

    def pose(self, *args):
        T = np.array(self.model.pose(*args).matrix)
        T[0, 3] += self.dx_m
        return SimpleNamespace(matrix=T)

    def zero_jacobian(self, *args):
        return self.model.zero_jacobian(*args)


class _BrokenSensor:
    """An F/T source that fails mid-skill, as a sensor driver might."""

    def __init__(self, source, after_ticks):
        self.source, self.left = source, after_ticks
        self.in_base_frame = source.in_base_frame

    def read(self, state, out):
        self.left -= 1
        if self.left < 0:
            raise OSError("F/T sensor unplugged")
        self.source.read(state, out)


def test_free_space_skill_is_tracked(on_box, line):
    """5 cm above the box, f_d = 0: pure impedance tracking; the pad face follows x_d within
    5 mm (measured: ~3 mm at most, the lag behind a 5 cm/s reference)."""
    run = on_box["air"]
    n = run.trace.steps
    err = np.linalg.norm(run.trace.pos[1:n] - _part(line, 1.0, lift_m=0.05).position_m[1:n], axis=1)
    assert run.fault is None and n == 101
    assert err.max() < 0.005, f"pose error up to {err.max() * 1000:.1f} mm"
    assert not run.trace.contact[:n].any()


def test_our_kinematics_are_frankys_model_and_a_different_one_refuses_to_run(on_box):
    """EE pose and zero Jacobian from Franka's DH table and the robot's F_T_EE, against
    franky's model at 20 random joint configurations: equal to machine precision (measured
    4e-16 m, rotation and Jacobian entries 1.8e-15). A model 2 mm off refuses in one line."""
    assert on_box["kin_diffs"].max() < 1e-12, on_box["kin_diffs"].max(axis=0)
    message = on_box["refused"]
    assert "\n" not in message and "not starting" in message and "EE position 2 mm" in message


def test_wipe_tracks_5_n_and_the_tank_accounts_for_every_step(on_box):
    run = on_box["wipe"]
    t, s = run.trace, summarize(run.trace)
    assert run.fault is None and t.steps == 301
    assert s["force_rmse"] <= 1.0, s
    assert abs(s["mean_normal_force"] - 5.0) < 0.5, s
    k = np.arange(1, t.steps)
    balance = t.tank_energy_j[k - 1] + t.energy_injected_j[k] - t.energy_drawn_j[k] - t.tank_energy_j[k]
    assert np.abs(balance).max() < 1e-9
    assert np.allclose(t.power_w[k] * 0.01, t.energy_drawn_j[k], rtol=0, atol=1e-12)
    assert 0 < s["energy_drawn_total"] < 5.0


def test_valve_closes_when_the_tank_runs_dry(on_box):
    run = on_box["dry"]
    t = run.trace
    closed = np.flatnonzero(~t.valve[:t.steps])
    assert closed.size, "a 0.05 J tank should run dry"
    assert t.tank_energy_j[closed[0]] < 1e-3
    assert np.all(t.energy_drawn_j[closed[0] + 1:t.steps] <= 1e-12)  # shut valve, nothing paid
    assert run.ticks.valve_open[:50].all() and not run.ticks.valve_open[-1]


def test_surface_ending_mid_wipe_is_halted_by_the_watch(on_box):
    """The box ends at y = 0.03 m, past the middle of the line: the watch halts the skill before
    the pad falls far, and the run stops ``BRAKE_S`` later."""
    run = on_box["edge"]
    t, ticks = run.trace, run.ticks
    assert t.halted_at_s is not None, "the watch should halt when the surface ends"
    assert 3.0 < t.halted_at_s < 4.5 and run.fault is None
    i = int(round(t.halted_at_s * 1000)) - 1
    assert ticks.halted[i:].all() and not ticks.valve_open[i + 1:].any()
    assert 0.30 - ticks.tcp_z_m[i:].min() < 0.01  # the pad fell less than 1 cm below the box top
    assert len(ticks) == i + 1 + 200               # braked for BRAKE_S, then stopped


def test_record_loads_with_load_dataset_and_writes_the_same_bits_twice(on_box, tmp_path, line):
    run = on_box["wipe"]
    a = record.append_run(tmp_path / "a", run, _part(line, 3.0), split="train")
    record.append_run(a, on_box["dry"], _part(line, 1.5), split="val")
    frame = load_dataset(a)
    assert sorted(frame["split"].unique()) == ["train", "val"]
    assert len(frame) == 301 + 151
    assert np.allclose(frame[frame.split == "train"].power_w.to_numpy(), run.trace.power_w[:301])
    b = record.append_run(tmp_path / "b", run, _part(line, 3.0), split="train")
    for name in ("shards/shard_00000.parquet", "ticks/run_00000.parquet"):
        assert (a / name).read_bytes() == (b / name).read_bytes()


# One 1 s wipe on a fresh simulator, its record written to argv[1] (a child process: a second
# franky-sim server in one process fails, and a fresh one starts from the same physics).
_ONE_RUN = """
import sys
from tmskills.budget import ScalarBudget
from tmskills.control import ContactWatch
from tmskills.hardware import record, session
from tmskills.hardware.sim import PAD_BELOW_EE_M, Box, SimulatedFranka
from tmskills.skills.planner import line_across_centre
from tmskills.skill import Skill
line = line_across_centre("planar")
n = int(round(1.0 / line.dt_s)) + 1
skill = Skill(time_s=line.time_s[:n], position_m=line.position_m[:n], quat=line.quat[:n],
              twist=line.twist[:n], force_n=line.force_n, contact_start_s=line.contact_start_s,
              meta=dict(line.meta))
with SimulatedFranka(Box()) as sim:
    robot = session.connect(sim.hostname, simulated=True, ee_offset_m=PAD_BELOW_EE_M)
    run = session.execute(robot, skill, sim.force, ScalarBudget(200.0, ContactWatch()),
                          session.plan(robot, skill), speed_factor=0.5, pacer=sim)
    assert run.fault is None and sim.error is None, (run.fault, sim.error)
    assert sim.missed_commands == sim.missed_answers == 0
record.append_run(sys.argv[1], run, skill, split="train")
"""


def test_the_same_run_twice_records_the_same_bits(tmp_path):
    """Lockstep with the controller as pacer: each physics step waits for the command answering
    the last state, and the next state for the callback's torque, so two runs on fresh
    simulators record the same bytes (before the lockstep's fixes -- the settle read the
    sockets, several states went out at a motion's start -- 4 runs differed by up to 1.7 % in
    energy drawn)."""
    import shutil
    import subprocess
    import sys
    for name in ("a", "b"):
        # A fresh server's first joint motion now and then times out in libfranka ("UDP
        # receive: Timeout", cause not found; see docs/franka.md): that run is started again
        # from scratch, once. What is compared is two runs that both completed.
        for attempt in range(2):
            shutil.rmtree(tmp_path / name, ignore_errors=True)
            done = subprocess.run([sys.executable, "-c", _ONE_RUN, str(tmp_path / name)],
                                  capture_output=True, text=True, timeout=300)
            if done.returncode == 0 or "UDP receive: Timeout" not in done.stderr:
                break
        assert done.returncode == 0, done.stderr[-2000:]
    for name in ("shards/shard_00000.parquet", "ticks/run_00000.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_timing_is_measured_per_tick(on_box):
    timing = on_box["wipe"].timing
    assert len(timing.compute_s) == len(on_box["wipe"].ticks) == 3000
    assert timing.missed_ticks == 0          # lockstep: the simulator waits for every torque
    assert np.median(timing.compute_s) < 1e-3


def test_a_controller_fault_stops_the_robot_and_keeps_the_record(on_box, tmp_path, line):
    run = on_box["fault"]
    assert run.fault == "controller fault: OSError: F/T sensor unplugged"
    assert run.trace.steps == 71                      # row 0 and the 70 periods done before tick 701
    assert on_box["after_fault"].q_start.shape == (7,)
    out = record.append_run(tmp_path / "rec", run, _part(line, 1.5))
    frame = load_dataset(out)
    assert len(frame) == 71 and np.isfinite(frame["power_w"]).all()


def test_command_dry_run_on_the_simulator_and_one_line_errors(tmp_path, capsys, line):
    from tmskills.cli import main
    from tmskills.skills.csv_io import save_skill_csv
    csv = save_skill_csv(line, tmp_path / "wipe.csv")
    assert main(["franka", "--sim", "--skill", str(csv), "--dry-run", "--json"]) == 0
    assert '"dry_run": true' in capsys.readouterr().out
    assert main(["franka", "--skill", str(csv)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "give --host HOST (a robot) or --sim" in err
