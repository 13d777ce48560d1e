"""The robot back end against franky-sim on loopback: the simulation's controller over franky.

Skipped, saying why, where the [franka] extra (franky-control, franky-sim) is not installed.
Each run is real libfranka traffic to a simulated FR3 (tmskills.hardware.sim): ~2x slower than
real time on a loaded 2-core machine, so the skills here are a few seconds long.
"""

import json
import os
import signal
import socket
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("franky", reason="the [franka] extra is not installed (pip install -e '.[franka]')")
pytest.importorskip("franky_sim", reason="the [franka] extra is not installed (pip install -e '.[franka]')")

from tmskills.budget import ScalarBudget  # noqa: E402
from tmskills.control import ContactWatch, UficGains  # noqa: E402
from tmskills.data import load_dataset  # noqa: E402
from tmskills.errors import UserError  # noqa: E402
from tmskills.execute import summarize  # noqa: E402
from tmskills.hardware import kinematics, record, session, tick  # noqa: E402
from tmskills.hardware.sim import PAD_BELOW_EE_M, Box, SimulatedFranka  # noqa: E402
from tmskills.skill import Skill  # noqa: E402
from tmskills.skills.planner import line_across_centre  # noqa: E402


def _part(skill: Skill, seconds: float, *, lift_m: float = 0.0, force_n=None) -> Skill:
    n = int(round(seconds / skill.dt_s)) + 1
    pos = skill.position_m[:n].copy()
    pos[:, 2] += lift_m
    return Skill(
        time_s=skill.time_s[:n],
        position_m=pos,
        quat=skill.quat[:n],
        twist=skill.twist[:n],
        force_n=skill.force_n if force_n is None else force_n,
        contact_start_s=min(skill.contact_start_s, skill.time_s[n - 1]),
        meta=dict(skill.meta),
    )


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
        air = _run(
            sim,
            robot,
            _part(line, 1.0, lift_m=0.05, force_n=0.0),
            ScalarBudget(200.0),
            gains=UficGains(stiffness_trans=(1000.0, 1000.0, 1000.0)),
        )
        edge = _run(sim, robot, line, ScalarBudget(200.0, ContactWatch()))
        broken = _BrokenSensor(sim.force, after_ticks=700)
        fault = session.execute(
            robot,
            _part(line, 1.5),
            broken,
            ScalarBudget(200.0, ContactWatch()),
            session.plan(robot, _part(line, 1.5)),
            speed_factor=0.5,
            pacer=sim,
        )
        after_fault = session.plan(robot, _part(line, 1.0))  # the robot still answers
        # SIGTERM mid-wipe, sent from the callback's thread to this process.
        term = session.execute(
            robot,
            _part(line, 1.5),
            _Signal(sim.force, 800, signal.SIGTERM),
            ScalarBudget(200.0, ContactWatch()),
            session.plan(robot, _part(line, 1.5)),
            speed_factor=0.5,
            pacer=sim,
        )
        # A wrong EE frame: the pad face 17 cm above where the controller thinks it is.
        _set_ee_offset(robot, 0.2)
        above = _run(sim, robot, _part(line, 2.0), ScalarBudget(200.0, ContactWatch()))
        _set_ee_offset(robot, PAD_BELOW_EE_M)
        state = robot.state
        rng = np.random.default_rng(0)
        kin_diffs = [
            kinematics.model_difference(robot.model, rng.uniform(Q_MIN, Q_MAX), state.F_T_EE, state.EE_T_K)
            for _ in range(20)
        ]
        with pytest.raises(UserError) as refused:
            kinematics.check_against_model(_ShiftedModel(robot.model, 0.002), state)
        assert sim.missed_commands == 0 and sim.error is None
    # The callback calls the specialisation the warm-up compiled, none compiled in the 1 kHz loop.
    assert len(tick.robot_tick.signatures) == 1, tick.robot_tick.signatures
    return {
        "wipe": wipe,
        "dry": dry,
        "air": air,
        "edge": edge,
        "fault": fault,
        "term": term,
        "above": above,
        "after_fault": after_fault,
        "kin_diffs": np.array(kin_diffs),
        "refused": str(refused.value),
    }


Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])  # Franka's
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])  # joint limits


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


def _set_ee_offset(robot, offset_m):
    import time

    ne_t_ee = np.eye(4)
    ne_t_ee[2, 3] = offset_m
    robot.set_ee(ne_t_ee.flatten(order="F").tolist())
    time.sleep(0.05)


class _Signal:
    """A force source that sends this process ``signum`` after some ticks (a user's kill)."""

    def __init__(self, source, after_ticks, signum):
        self.source, self.left, self.signum = source, after_ticks, signum
        self.in_base_frame = source.in_base_frame

    def read(self, state, out):
        self.left -= 1
        if self.left == 0:
            os.kill(os.getpid(), self.signum)
        self.source.read(state, out)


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
    closed = np.flatnonzero(~t.valve[: t.steps])
    assert closed.size, "a 0.05 J tank should run dry"
    assert t.tank_energy_j[closed[0]] < 1e-3
    assert np.all(t.energy_drawn_j[closed[0] + 1 : t.steps] <= 1e-12)  # shut valve, nothing paid
    assert run.ticks.valve_open[:50].all() and not run.ticks.valve_open[-1]


def test_surface_ending_mid_wipe_is_halted_by_the_watch(on_box):
    """The box ends at y = 0.03 m, past the middle of the line: the watch halts the skill before
    the pad falls far, and the run stops ``BRAKE_S`` later."""
    run = on_box["edge"]
    t, ticks = run.trace, run.ticks
    assert t.halted_at_s is not None, "the watch should halt when the surface ends"
    assert 3.0 < t.halted_at_s < 4.5 and run.fault is None
    i = int(round(t.halted_at_s * 1000)) - 1
    assert ticks.halted[i:].all() and not ticks.valve_open[i + 1 :].any()
    assert 0.30 - ticks.tcp_z_m[i:].min() < 0.01  # the pad fell less than 1 cm below the box top
    assert len(ticks) == i + 1 + 200  # braked for BRAKE_S, then stopped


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
        for _attempt in range(2):
            shutil.rmtree(tmp_path / name, ignore_errors=True)
            done = subprocess.run(
                [sys.executable, "-c", _ONE_RUN, str(tmp_path / name)], capture_output=True, text=True, timeout=300
            )
            if done.returncode == 0 or "UDP receive: Timeout" not in done.stderr:
                break
        assert done.returncode == 0, done.stderr[-2000:]
    for name in ("shards/shard_00000.parquet", "ticks/run_00000.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_timing_is_measured_per_tick(on_box):
    timing = on_box["wipe"].timing
    assert len(timing.compute_s) == len(on_box["wipe"].ticks) == 3000
    assert timing.missed_ticks == 0  # lockstep: the simulator waits for every torque
    assert np.median(timing.compute_s) < 1e-3


def test_a_controller_fault_stops_the_robot_and_keeps_the_record(on_box, tmp_path, line):
    run = on_box["fault"]
    assert run.fault == "controller fault: OSError: F/T sensor unplugged"
    assert run.trace.steps == 71  # row 0 and the 70 periods done before tick 701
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


def test_sigterm_in_the_torque_loop_stops_safely_and_keeps_a_loadable_record(on_box, tmp_path, line):
    """SIGTERM takes Ctrl-C's way (tmskills.hardware.franka.stop_signals): the run ends in
    safe_stop with one line, the periods done before it are kept, the record loads."""
    run = on_box["term"]
    assert run.fault == "interrupted (SIGTERM)"
    assert 75 <= run.trace.steps <= 100  # the signal came at tick 800, the run ended soon after
    frame = load_dataset(record.append_run(tmp_path / "rec", run, _part(line, 1.5)))
    assert len(frame) == run.trace.steps and np.isfinite(frame["power_w"]).all()


def test_sighup_is_a_stop_signal_too_and_only_once():
    import time

    from tmskills.hardware.franka import StopSignal, stop_signals

    before = signal.getsignal(signal.SIGHUP)
    with pytest.raises(StopSignal) as stop, stop_signals():
        os.kill(os.getpid(), signal.SIGHUP)
        time.sleep(1.0)
    assert stop.value.name == "SIGHUP" and isinstance(stop.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGHUP) is before  # the handlers are put back


def test_a_pad_that_never_touches_ends_in_a_fault_not_a_completed_run(on_box):
    """--ee-offset 0.2 (pad face 17 cm above the controller's TCP): measured before the limits,
    the run drew 0.65 J, never touched and reported completed 1.0. Now the contact check ends it
    1 s after the plan's contact phase began, and the summary says so."""
    from tmskills.commands.franka import _summary

    run = on_box["above"]
    assert run.fault.startswith("no contact 1 s after the plan's contact at 0.60 s") and "--ee-offset" in run.fault
    assert run.info["limit_fault"] == tick.F_NO_CONTACT and run.trace.steps == 161
    s = _summary(run, None, None)
    assert s["ended_by"] == "fault" and not s["halted"]
    assert s["completed"] == pytest.approx(1.6 / 2.0)  # the share of the skill's time it ran
    assert s["peak_force"] == 0.0 and s["energy_refused_total"] == 0.0


def test_limits_and_halts_in_the_summary_of_runs_that_went_well(on_box):
    from tmskills.commands.franka import _summary

    wipe, edge = _summary(on_box["wipe"], None, None), _summary(on_box["edge"], None, None)
    assert wipe["ended_by"] == "end" and wipe["completed"] == 1.0 and not wipe["halted"]
    assert 5.0 < wipe["peak_force"] < wipe["force_limit"] == 15.0  # measured 7.3 N
    assert wipe["tank_max"] == 1000.0 and wipe["energy_refused_total"] == 0.0
    assert edge["halted"] and edge["halted_by"] == "contact watch" and edge["ended_by"] == "halt"
    assert edge["completed"] < 0.9 and edge["halted_at_s"] == on_box["edge"].trace.halted_at_s
    # A schedule's valve that shuts for a few steps during the approach and opens again: the
    # skill still ran to its end (completed 1.0; before, the summary said 0.035).
    import dataclasses

    run = on_box["wipe"]
    valve = run.trace.valve.copy()
    valve[3:6] = False
    briefly = dataclasses.replace(run, trace=dataclasses.replace(run.trace, valve=valve))
    s = _summary(briefly, None, None)
    assert s["completed"] == 1.0 and s["completed_first_close"] == pytest.approx(0.01)
    # The share of contact-phase ticks with the valve shut: none with the ample tank, the rest
    # from the watch's halt to the robot's stop (measured 0.056), and a few ticks shut mid-wipe.
    assert wipe["valve_shut_ratio"] == 0.0 and 0.01 < edge["valve_shut_ratio"] < 0.3
    open_ticks = run.ticks.valve_open.copy()
    open_ticks[2000:2050] = False
    shut = _summary(dataclasses.replace(run, ticks=dataclasses.replace(run.ticks, valve_open=open_ticks)), None, None)
    assert 0.0 < shut["valve_shut_ratio"] < 0.05 and shut["completed"] == 1.0


# The command on a fresh simulator in a child process: the pad face 8 cm below where the
# controller thinks it is (--ee-offset -0.05 on franky-sim, whose pad is 3 cm below its EE).
def test_command_with_a_wrong_ee_offset_stops_at_the_force_limit_and_records_the_plan(tmp_path, line):
    import hashlib
    import subprocess
    import sys

    from tmskills.skills.csv_io import save_skill_csv

    csv = save_skill_csv(_part(line, 1.5), tmp_path / "wipe.csv")
    rec = tmp_path / "rec"
    for _attempt in range(2):  # a fresh server's first motion may time out once (see above)
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "tmskills.cli",
                "franka",
                "--sim",
                "--skill",
                str(csv),
                "--ee-offset",
                "-0.05",
                "--speed-factor",
                "0.5",
                "--record",
                str(rec),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        if "UDP receive: Timeout" not in done.stderr:
            break
    assert done.returncode == 1, done.stderr[-2000:]
    err = done.stderr.strip()
    assert err.count("\n") == 0 and err.startswith("tmskills franka: stopped safely: force limit:"), err
    summary = json.loads(done.stdout)
    assert summary["ended_by"] == "fault" and summary["completed"] < 1.0 and summary["peak_force"] > 15.0
    plans = record.run_plans(rec)
    assert plans[0]["csv_sha256"] == hashlib.sha256(csv.read_bytes()).hexdigest()
    assert plans[0]["pattern"] == "line" and plans[0]["f_d_n"] == 5.0
    assert len(load_dataset(rec)) == summary["ticks"] // 10 + 1


def test_older_records_without_plans_load_with_a_warning(on_box, tmp_path, line):
    out = record.append_run(tmp_path / "old", on_box["fault"], _part(line, 1.5))
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["runs"][0]["plan"]  # as a record of the previous version
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.warns(UserWarning, match="1 of 1 runs were recorded without their plan"):
        assert record.run_plans(out) == [None]
    with pytest.warns(UserWarning, match=f"{out}: 1 of 1 runs were recorded without their plan") as caught:
        assert len(load_dataset(out)) == 71
    assert len(caught) == 1  # once, naming the folder


def test_a_collections_faulted_and_halted_runs_are_rejected_with_their_reason_not_labels(on_box, tmp_path, line):
    """A collection records every run; one that faulted (no contact: the pad never touched) or was
    halted (the surface ended) is a rejected skill with its reason, no rows; the record loads
    with the good run only, and is complete once the planned count ran."""
    from tmskills.commands.franka import DEFAULT_ROBOT_CONFIG
    from tmskills.data import load_config
    from tmskills.data.config import jobs_for
    from tmskills.hardware import collection

    config = load_config(str(DEFAULT_ROBOT_CONFIG), preset="quick", out=str(tmp_path / "rec"))
    jobs = jobs_for(config)
    block = collection.collection_block(config, jobs)
    runs = [("wipe", _part(line, 3.0)), ("above", _part(line, 2.0)), ("edge", line)]
    for (name, skill), job in zip(runs, jobs):
        why = collection.rejection(on_box[name], config)
        out = record.append_run(
            tmp_path / "rec",
            on_box[name],
            skill,
            split=job.split,
            skill_id=collection.skill_id(job),
            rejected=why,
            collection=block,
        )
    manifest = json.loads((out / "manifest.json").read_text())
    rejected = manifest["skills_rejected"]
    assert sorted(rejected) == [collection.skill_id(j) for j in jobs[1:]]
    assert rejected[collection.skill_id(jobs[1])].startswith("no contact 1 s after the plan's contact")
    assert rejected[collection.skill_id(jobs[2])].startswith("halted by the contact watch at t = 3.")
    assert manifest["complete"] and manifest["skills_kept"] == 1 and manifest["splits"] == {jobs[0].split: 1}
    frame = load_dataset(out)
    assert list(frame["skill_id"].unique()) == [collection.skill_id(jobs[0])] and len(frame) == 301


def test_command_refuses_every_bad_flag_and_target_before_anything_moves(tmp_path, capsys, line, monkeypatch):
    """Nothing starts (the simulator would: its start is made to fail the test) and nothing is
    written: each case is one line, exit 2, naming the flag or the condition."""
    import franky

    from tmskills.cli import main
    from tmskills.hardware import sim as sim_module
    from tmskills.skills.csv_io import save_skill_csv

    csv = str(save_skill_csv(line, tmp_path / "wipe.csv"))
    dataset = tmp_path / "dataset"
    dataset.mkdir()
    (dataset / "manifest.json").write_text(json.dumps({"schema_version": 1, "config": {}}))
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    monkeypatch.setattr(sim_module.SimulatedFranka, "__enter__", lambda self: pytest.fail("the simulator started"))
    cases = [
        (["--split", "bogus"], "--split must be one of train, val, test"),
        (["--split", "bogus", "--record", str(tmp_path / "new")], "--split must be one of"),
        (["--split", "val"], "--split names the recorded run's split: give --record"),
        (["--record", str(dataset)], "--record " + str(dataset) + " is a dataset"),
        (["--record", str(other)], "is not a tmskills robot record"),
        (["--record", str(tmp_path / "new"), "--dry-run"], "--record with --dry-run"),
        (["--speed-factor", "1e-9"], "--speed-factor must be a finite number in [0.01, 1]"),
        (["--tank-energy", "2000", "--tank-max", "1000"], "above the tank's ceiling --tank-max"),
        (["--force-limit", "2"], "--force-limit"),
        (["--depth-limit", "-1"], "--depth-limit"),
        (["--box-size", "0.4"], "--box-size takes two numbers"),
        (["--box-centre", "0.1,0"], "into the robot's base"),
        (["--board-drop", "0.5"], "--board-drop must be a finite number in (0, 0.3)"),
        (["--model", str(tmp_path), "--tank-energy", "5"], "--tank-energy is the scalar budget's"),
        (["--record", ""], "--record is empty"),  # not read as no --record: a run with no record
        (["--model", ""], "--model is empty"),  # not read as no --model: the scalar budget instead
        # A ceiling below the scalar budget's default 200 J is no conflict with --model (which
        # refuses --tank-energy): the model is what is wrong here, not --tank-energy.
        (["--model", str(tmp_path / "none"), "--tank-max", "50"], "no trained model at"),
    ]
    for extra, expected in cases:
        assert main(["franka", "--sim", "--skill", csv, *extra]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and expected in err, (extra, err)
    assert not (tmp_path / "new").exists() and sorted(p.name for p in other.iterdir()) == ["notes.txt"]

    # A skill planned on another surface than franky-sim's planar box (an inclined line's start
    # lies inside the box: the move to the start pressed the pad in at 141 N).
    inclined = str(save_skill_csv(line_across_centre("inclined"), tmp_path / "inclined.csv"))
    assert main(["franka", "--sim", "--skill", inclined]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "was planned on 'inclined'; franky-sim's box is the 'planar'" in err

    # 127.0.0.1:1337 taken (by this socket, or by a simulator beside this test).
    with socket.socket() as held:
        held.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # past a test's TIME_WAIT
        try:
            held.bind(("127.0.0.1", 1337))
            held.listen()
        except OSError:
            pass
        assert main(["franka", "--sim", "--skill", csv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "127.0.0.1:1337 is taken" in err

    assert main(["franka", "--host", "10.255.255.1", "--skill", csv, "--board-drop", "0.12"]) == 2
    assert "--board-drop shapes franky-sim's scene: give --sim" in capsys.readouterr().err

    # A desktop kernel: libfranka's RealtimeException, as franky raises it on connecting.
    def no_realtime(*args, **kwargs):
        raise franky.RealtimeException("libfranka: Running kernel does not have realtime capabilities.")

    monkeypatch.setattr(session, "connect", no_realtime)
    assert main(["franka", "--host", "10.255.255.1", "--skill", csv, "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "PREEMPT_RT" in err and "docs/franka.md" in err


def test_a_udp_timeout_in_the_move_to_the_start_connects_again_once(tmp_path, capsys, line, monkeypatch):
    """libfranka's "UDP receive: Timeout" in the move to the start leaves a dead connection: the
    command connects again (a fresh simulator with --sim) and tries once more, then one line."""
    from tmskills.cli import main
    from tmskills.skills.csv_io import save_skill_csv

    csv = str(save_skill_csv(line, tmp_path / "wipe.csv"))
    connects, outcomes = [], []
    reach = SimpleNamespace(q_start=np.zeros(7), describe=lambda: "start q = ...")

    def execute(*args, **kwargs):
        raise outcomes.pop(0)

    monkeypatch.setattr(session, "connect", lambda host, **kw: connects.append(host) or object())
    monkeypatch.setattr(session, "plan", lambda robot, skill: reach)
    monkeypatch.setattr(session, "execute", execute)
    timeout = RuntimeError("libfranka: UDP receive: Timeout")
    outcomes[:] = [timeout, timeout]
    assert main(["franka", "--host", "172.16.0.2", "--skill", csv, "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(connects) == 2 and "connecting again" in err[0]
    assert err[1].startswith("tmskills franka: error: the move to the start timed out twice") and len(err) == 2
    connects.clear()
    outcomes[:] = [timeout, KeyboardInterrupt()]  # the second try got as far as Ctrl-C
    assert main(["franka", "--host", "172.16.0.2", "--skill", csv, "--json"]) == 130
    assert len(connects) == 2 and "nothing recorded" in capsys.readouterr().err


def test_model_runs_take_the_margin_of_the_stored_calibration(tmp_path, capsys, line):
    """--model: the schedule's margin is the checkpoint's calibration (tmskills calibrate); a
    model without one falls back to +10 % and says so."""
    import torch

    from tmskills.commands.franka import _budget
    from tmskills.learn import EnergyEstimator
    from tmskills.learn.model import ModelConfig, PowerNet
    from tmskills.learn.scaling import Scaler
    from tmskills.morph import calibration as cal

    torch.manual_seed(0)
    path = tmp_path / "model.pt"
    EnergyEstimator(
        PowerNet(ModelConfig(n_static=1)), Scaler([0.0] * 12, [1.0] * 12, [5.0], [2.0], 1.1, 0.05), ("f_d_n",)
    ).save(path)
    args = SimpleNamespace(model=str(tmp_path), friction=0.4, tank_energy=200.0, no_watch=False)
    budget, margin = _budget(args, line)
    assert margin == {"margin": 0.10, "source": "default (the model has no calibration)"}
    assert budget.margin == 0.10 and "has no calibration" in capsys.readouterr().err
    cal.save_calibration(path, cal.Calibration(0.95, 1.0745, tuple(np.linspace(0.9, 1.1, 30))))
    budget, margin = _budget(args, line)
    assert margin["source"] == "calibration" and budget.margin == pytest.approx(0.0745)


def _collect(out, *extra):
    """``tmskills franka collect --sim --quick`` in a child process (one franky-sim per process)."""
    import subprocess
    import sys

    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tmskills.cli",
            "franka",
            "collect",
            "--sim",
            "--quick",
            "--out",
            str(out),
            "--speed-factor",
            "0.5",
            "--no-progress",
            "--json",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_collect_records_a_config_resumes_after_sigterm_and_its_data_feeds_the_learning_loop(tmp_path, capsys):
    """`tmskills franka collect --sim --quick`: the config's three planned 2 s lines (one per
    split), stopped by SIGTERM after the first run and resumed; the record has the config's
    hash, each run's plan identity (its CSV's sha256, seed, f_d, speed, duration as planned),
    loads with load_dataset, and evaluate, finetune and calibrate take it."""
    import hashlib
    import time

    from synthetic_data import make_frame

    from tmskills.cli import main
    from tmskills.commands.franka import DEFAULT_ROBOT_CONFIG
    from tmskills.data import load_config
    from tmskills.data.config import jobs_for
    from tmskills.learn import TrainConfig, train

    out = tmp_path / "rec"
    child = _collect(out)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and child.poll() is None:  # SIGTERM once a run is recorded
        if (out / "manifest.json").exists() and json.loads((out / "manifest.json").read_text())["runs"]:
            child.send_signal(signal.SIGTERM)
            break
        time.sleep(0.1)
    stdout, stderr = child.communicate(timeout=240)
    assert child.returncode == 143, stderr[-2000:]
    first = json.loads(stdout)
    assert first["stopped_by"] == "SIGTERM" and 1 <= first["runs_done"] < 3 and not first["complete"]
    assert "stopped safely (SIGTERM)" in stderr and "--resume" in stderr
    with pytest.raises(UserError, match="incomplete robot collection"):
        load_dataset(out)
    # Refused before anything moves (nothing starts: exit 2, one line): no --resume, another config.
    assert main(["franka", "collect", "--sim", "--quick", "--out", str(out)]) == 2
    assert "already holds a robot collection; pass --resume" in capsys.readouterr().err
    assert main(["franka", "collect", "--sim", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "recorded with a different config" in err

    stdout, stderr = _collect(out, "--resume").communicate(timeout=300)
    done = json.loads(stdout)
    assert done["complete"] and done["runs_done"] == 3 and done["runs_recorded_now"] == 3 - first["runs_done"]
    config = load_config(str(DEFAULT_ROBOT_CONFIG), preset="quick", out=str(out))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config_hash"] == config.data_hash() == done["config_hash"]
    assert manifest["config"] == config.to_dict() and manifest["versions"]["franky-sim"]
    jobs = jobs_for(config)
    assert [r["skill_id"] for r in manifest["runs"]] == [f"franka-{j.skill_id}" for j in jobs]
    for run, job in zip(manifest["runs"], jobs):
        plan = run["plan"]
        csv = out / "plans" / plan["csv"]
        assert plan["csv_sha256"] == hashlib.sha256(csv.read_bytes()).hexdigest()
        assert (plan["seed"], plan["pattern"], plan["f_d_n"], plan["speed_m_s"], run["split"]) == (
            job.seed,
            job.pattern,
            job.force_n,
            job.speed_m_s,
            job.split,
        )
        assert plan["duration_s"] == pytest.approx(job.duration_s + 0.6, abs=0.02)  # with the approach
        assert run["timing"]["missed_ticks"] == 0
    assert sorted(r["split"] for r in manifest["runs"]) == ["test", "train", "val"]
    assert not manifest["skills_rejected"], manifest["skills_rejected"]  # 2 s lines all keep contact
    frame = load_dataset(out)
    assert sorted(frame["split"].unique()) == ["test", "train", "val"] and frame["power_w"].notna().all()

    # The learning loop on it: a tiny model "trained in simulation" (the synthetic frame).
    base = tmp_path / "base"
    cfg = TrainConfig(epochs=1, batch_size=32, lr=1e-3, device="cpu", filters=16, decoder_hidden=16)
    train(make_frame(6, 150).assign(friction=0.4), cfg, out_dir=base, progress=False)
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(base),
                "--data",
                str(out),
                "--no-plots",
                "--json",
                "--out",
                str(tmp_path / "eval"),
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["robot-test"]["n_skills"] == 1
    assert (
        main(
            [
                "finetune",
                "--model",
                str(base),
                "--data",
                str(out),
                "--skills",
                "1",
                "--epochs",
                "1",
                "--quiet",
                "--out",
                str(tmp_path / "ft"),
            ]
        )
        == 0
    )
    assert "on 1 of 1 'train' skills" in capsys.readouterr().out
    assert main(["calibrate", "--model", str(tmp_path / "ft"), "--data", str(out), "--level", "0.5", "--json"]) == 0
    calibrated = json.loads(capsys.readouterr().out)
    assert (calibrated["split"], calibrated["n_skills"], calibrated["test_n_skills"]) == ("val", 1, 1)


CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_collect_refuses_bad_flags_configs_and_folders_before_anything_moves(tmp_path, capsys, monkeypatch):
    """Each case one line, exit 2, naming the flag, the config key or the folder; the simulator
    never starts and nothing is written."""
    from tmskills.cli import main
    from tmskills.hardware import sim as sim_module

    monkeypatch.setattr(sim_module.SimulatedFranka, "__enter__", lambda self: pytest.fail("the simulator started"))
    dataset, other, single = tmp_path / "dataset", tmp_path / "other", tmp_path / "single"
    for folder, manifest in (
        (dataset, {"schema_version": 1, "config": {}}),
        (single, {"schema_version": 1, "source": "franka", "runs": []}),
    ):
        folder.mkdir()
        (folder / "manifest.json").write_text(json.dumps(manifest))
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    two = tmp_path / "two.toml"
    two.write_text('frictions = [0.4, 0.3]\n[surfaces.planar]\nskills_per_pattern = 1\nsplit = "test"\n')
    new = str(tmp_path / "new")
    cases = [
        (["--sim", "--host", "172.16.0.2", "--out", new], "give --host HOST (a robot) or --sim"),
        (["--sim", "--quick", "--preset", "demo", "--out", new], "--quick is --preset quick"),
        (["--sim", "--preset", "nope", "--out", new], "no preset 'nope'"),
        (
            ["--sim", "--config", str(CONFIGS / "collect.toml"), "--out", new],
            "procedural surfaces (bumps-0000, bumps-0001, bumps-0002, ... 100 in all) exist only in the simulator",
        ),
        (
            ["--sim", "--config", str(CONFIGS / "collect.toml"), "--preset", "paper", "--out", new],
            "franky-sim's box is the 'planar' surface",
        ),
        (["--sim", "--config", str(two), "--out", new], "franky-sim's box has one friction"),
        (
            ["--host", "172.16.0.2", "--config", str(CONFIGS / "collect_varied.toml"), "--out", new],
            "a robot has its own",
        ),
        (["--sim", "--quick", "--speed-factor", "2", "--out", new], "--speed-factor must be a finite number"),
        (["--sim", "--quick", "--out", str(dataset)], "is a dataset, not a robot record"),
        (["--sim", "--quick", "--out", str(other)], "is not a tmskills robot record"),
        (["--sim", "--quick", "--out", str(single)], "a record of single runs"),
    ]
    for argv, expected in cases:
        assert main(["franka", "collect", *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and expected in err, (argv, err)
    assert not (tmp_path / "new").exists() and sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    assert sorted(p.name for p in single.iterdir()) == ["manifest.json"]

    # Refused while connecting (a desktop kernel): nothing ran, so nothing is left behind, not
    # the plans it wrote, nor its lock, nor the folder (they were before).
    import franky

    def no_realtime(*args, **kwargs):
        raise franky.RealtimeException("libfranka: Running kernel does not have realtime capabilities.")

    monkeypatch.setattr(session, "connect", no_realtime)
    assert main(["franka", "collect", "--host", "10.255.255.1", "--quick", "--out", new, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "PREEMPT_RT" in err
    assert not (tmp_path / "new").exists()
