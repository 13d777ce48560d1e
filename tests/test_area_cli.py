"""`tmskills wipe-area` at its edges (tmskills/commands/wipe_area.py, tmskills/area/api.py) and
the atomic video writer (tmskills/morph/video.py): every refusal one line, exit 2, nothing
written or overwritten; the lane map keyed by the model that built it; one job per --out."""

import numpy as np
import pytest
import torch
from synthetic_data import make_frame

from tmskills.area.api import lane_map_for, model_digest
from tmskills.area.lane_map import lane_key
from tmskills.cli import main
from tmskills.commands.wipe_area import LOCK
from tmskills.errors import UserError
from tmskills.io import exclusive_folder
from tmskills.learn import TrainConfig, train
from tmskills.learn.heatmap import EnergyMap

torch.set_num_threads(2)
SQUARE = "-0.05,-0.05;0.05,-0.05;0.05,0.05;-0.05,0.05"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    cfg = TrainConfig(
        epochs=1, batch_size=32, lr=1e-3, device="cpu", filters=16, decoder_hidden=16, train_friction=None
    )
    folder = tmp_path_factory.mktemp("tcn")
    train(make_frame(6, 150).assign(friction=0.4), cfg, progress=False).estimator.save(folder / "model.pt")
    return folder


def _wipe_area(capsys, *flags):
    code = main(["wipe-area", *flags])
    captured = capsys.readouterr()
    return code, captured.err.strip(), captured.out


def _lane_map(surface="planar", **settings) -> EnergyMap:
    from tmskills.skills.surface_model import scanned_surface

    model = scanned_surface(surface)
    u = np.linspace(*model.extent_uv[0], 3)
    v = np.linspace(*model.extent_uv[1], 3)
    energy = {lane_key(a, s): np.ones((3, 3)) for a in "uv" for s in (0.03, 0.05)}
    base = {"kind": "lanes", "force_n": 5.0, "friction": 0.4, "speeds_m_s": [0.03, 0.05], "length_m": 0.1}
    return EnergyMap(surface, u, v, energy, model.origin_m, model.axes, {**base, **settings})


def test_an_empty_out_is_refused_and_nothing_is_written(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err, _ = _wipe_area(capsys, "--model", "m", "--surface", "planar", "--out", "")
    assert code == 2 and "--out is empty" in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_a_region_whose_first_coordinate_is_negative_is_a_value_not_a_flag(tmp_path, capsys):
    """argparse reads '-0.05,...' as an unknown flag unless told otherwise: the job must get as
    far as the model (which is missing here), not stop in argparse."""
    code, err, _ = _wipe_area(
        capsys,
        "--model",
        str(tmp_path / "none"),
        "--surface",
        "planar",
        "--region",
        SQUARE,
        "--out",
        str(tmp_path / "o"),
    )
    assert code == 2 and "expected one argument" not in err and "none" in err and "\n" not in err
    from tmskills.cli import build_parser

    args = build_parser().parse_args(["wipe-area", "--model", "m", "--region", SQUARE])
    assert args.region == SQUARE


def _bad_maps(tmp_path, digest):
    csv = tmp_path / "notes.npz"
    csv.write_text("u,v,energy\n0,0,1\n")
    good = tmp_path / "good.npz"
    _lane_map(model_sha256=digest).save(good)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    heat = tmp_path / "heat.npz"
    EnergyMap(
        "planar", np.arange(3.0), np.arange(3.0), {"random": np.ones((3, 3))}, np.zeros(3), np.eye(3), {"seed": 0}
    ).save(heat)
    other_surface = tmp_path / "curved_lanes.npz"
    _lane_map("curved", model_sha256=digest).save(other_surface)
    other_model = tmp_path / "other_model.npz"
    _lane_map(model_sha256="0" * 64).save(other_model)
    return [
        (csv, "not a readable heat map"),
        (truncated, "not a readable heat map"),
        (heat, "not a lane map"),
        (other_surface, "lane map of 'curved'"),
        (other_model, "another model"),
    ]


def test_a_map_that_is_not_this_surfaces_lane_map_is_refused_and_left_as_it_is(model_dir, tmp_path, capsys):
    digest = model_digest(model_dir)
    for path, words in _bad_maps(tmp_path, digest):
        before = path.read_bytes()
        out = tmp_path / f"out_{path.stem}"
        code, err, _ = _wipe_area(
            capsys,
            "--model",
            str(model_dir),
            "--surface",
            "planar",
            "--region",
            SQUARE,
            "--map",
            str(path),
            "--out",
            str(out),
        )
        assert code == 2 and words in err and "--map" in err and "\n" not in err, (path.name, err)
        assert path.read_bytes() == before  # nothing overwritten
        assert not out.exists()  # nothing written: no folder, no lock


def test_the_job_cache_of_another_model_is_rebuilt_with_a_note_not_used(tmp_path):
    """A second --model into the same --out: the cached lane map is keyed by the checkpoint's
    digest; the first model's map is built again, and the user told so."""

    path = tmp_path / "lane_map_planar.npz"
    _lane_map(model_sha256="a" * 64).save(path)
    notes = []
    emap = lane_map_for(_Flat(), "planar", path, grid=(2, 2), model_sha256="b" * 64, note=notes.append)
    assert notes and "another model" in notes[0]
    assert emap.settings["model_sha256"] == "b" * 64
    assert np.all(emap.energy_j[lane_key("u", 0.05)] == 2.0)
    assert EnergyMap.load(path).settings["model_sha256"] == "b" * 64
    again = lane_map_for(None, "planar", path, grid=(2, 2), model_sha256="b" * 64, note=notes.append)
    assert len(notes) == 1 and np.all(again.energy_j[lane_key("v", 0.03)] == 2.0)  # loaded, no model run
    with pytest.raises(UserError, match="another model"):
        lane_map_for(None, "planar", path, grid=(2, 2), model_sha256="c" * 64, cache=False)


def test_a_second_job_into_the_same_out_is_refused_and_a_refused_job_leaves_no_lock(model_dir, tmp_path, capsys):
    out = tmp_path / "o"
    with exclusive_folder(out, LOCK, "tmskills wipe-area"):
        code, err, _ = _wipe_area(capsys, "--model", str(model_dir), "--surface", "planar", "--out", str(out))
        assert code == 2 and "being written by another tmskills wipe-area" in err and "\n" not in err
        assert (out / LOCK).exists()  # the holder's lock stays
    assert not (out / LOCK).exists()
    code, err, _ = _wipe_area(
        capsys, "--model", str(model_dir), "--surface", "planar", "--region", "1,1;2,1;2,2", "--out", str(out)
    )
    assert code == 2 and "outside the scanned patch" in err
    assert list(out.iterdir()) == []  # its own lock removed


@pytest.mark.parametrize(
    "flags, words",
    [
        (["--map", "lanes.csv"], "ending in .npz"),
        (["--region", "-0.1,0.005;-0.05,0.005;-0.05,0.06;-0.1,0.06", "--surface", "planar_hole"], "nowhere to press"),
        # Planned on another surface's scan: every stroke 1-2 cm into the executed one (it ran,
        # with 7,623 hits, exit 0, "wiped 99.6 %").
        (["--plan-on", "curved"], "--plan-on curved: its scan lies 12 mm (median) from planar's surface"),
        (["--plan-on", "inclined"], "not the same surface"),
    ],
)
def test_other_wrong_inputs_are_one_line(model_dir, tmp_path, capsys, flags, words):
    args = ["--model", str(model_dir), "--surface", "planar", "--out", str(tmp_path / "o")]
    code, err, _ = _wipe_area(capsys, *args, *flags)
    assert code == 2 and words in err and "\n" not in err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_a_video_is_written_as_mp4_where_imageio_ffmpeg_is_installed(tmp_path):
    """ffmpeg picks its container by the output name's ending: the temporary file must end in
    .mp4 too, or the write ends in a broken pipe (or an empty file)."""
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v3 as iio

    from tmskills.morph.video import write_video

    frames = [np.full((32, 48, 3), 40 * k, np.uint8) for k in range(6)]
    assert write_video(frames, tmp_path / "v.mp4", fps=5) is None
    back = iio.imread(tmp_path / "v.mp4")
    assert back.shape[0] == 6 and back.shape[1:3] == (32, 48)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]  # no temporary left


class _Flat:
    """An estimator whose every stroke costs 2 J: a lane map in no time."""

    def predict_energy(self, skills, batch_size):
        return None, np.full(len(skills), 2.0)


@pytest.fixture(scope="module")
def planar_map(model_dir, tmp_path_factory):
    """model_dir's lane map of planar, as the command would key it (priced by _Flat)."""
    from tmskills.skills.surface_model import scanned_surface

    path = tmp_path_factory.mktemp("maps") / "lanes.npz"
    lane_map_for(
        _Flat(),
        "planar",
        path,
        grid=(2, 2),
        model_sha256=model_digest(model_dir),
        model=scanned_surface("planar"),
        force_n=5.0,
        friction=0.4,
    )
    return path


def test_limits_that_pay_for_no_stroke_are_refused_before_anything_runs(model_dir, tmp_path, capsys):
    out = tmp_path / "o"
    code, err, _ = _wipe_area(
        capsys,
        "--model",
        str(model_dir),
        "--surface",
        "planar",
        "--region",
        SQUARE,
        "--time-s",
        "0.5",
        "--out",
        str(out),
    )
    assert code == 2 and "pay for none of the" in err and "--time-s" in err and "\n" not in err
    assert not out.exists()  # not even the lane map it built
    code, err, _ = _wipe_area(
        capsys,
        "--model",
        str(model_dir),
        "--surface",
        "planar",
        "--region",
        SQUARE,
        "--time-s",
        "0.5",
        "--map",
        str(tmp_path / "new" / "maps" / "m.npz"),
        "--out",
        str(out),
    )
    assert code == 2 and not (tmp_path / "new").exists() and not out.exists()  # nor the folders for it


def test_ctrl_c_mid_job_keeps_what_was_done(model_dir, planar_map, tmp_path, capsys, monkeypatch):
    """Ctrl-C 3 s into the first stroke: the summary is written (ended_by 'interrupted', the
    wiped area in it), exit 130, the lock gone and the user's map as it was."""
    import json

    from tmskills.area.job import AreaJob

    real = AreaJob._advance

    def ctrl_c_at_3_s(self, *args):
        if self._sim_s >= 3.0:
            raise KeyboardInterrupt
        return real(self, *args)

    monkeypatch.setattr(AreaJob, "_advance", ctrl_c_at_3_s)
    before = planar_map.read_bytes()
    out = tmp_path / "o"
    code, _, _ = _wipe_area(
        capsys,
        "--model",
        str(model_dir),
        "--surface",
        "planar",
        "--region",
        SQUARE,
        "--map",
        str(planar_map),
        "--no-progress",
        "--out",
        str(out),
    )
    summary = json.loads((out / "summary.json").read_text())
    assert code == 130 and summary["ended_by"] == "interrupted" and summary["strokes_run"] == 1
    assert 0 < summary["coverage"]["wiped_cm2"] <= summary["coverage"]["reachable_cm2"]
    assert not (out / LOCK).exists()
    assert planar_map.read_bytes() == before


def test_a_calibration_keeps_the_models_lane_maps_other_weights_do_not(model_dir, tmp_path):
    """tmskills calibrate rewrites the checkpoint (a margin) but not the network's predictions,
    which are all a lane map is: its maps stay this model's. Other weights are another model."""
    import shutil

    from tmskills.learn.checkpoint import write_calibration

    copy = tmp_path / "run"
    shutil.copytree(model_dir, copy)
    before, file_bytes = model_digest(copy), (copy / "model.pt").read_bytes()
    write_calibration(copy / "model.pt", {"margin": 0.05, "level": 0.95})
    assert (copy / "model.pt").read_bytes() != file_bytes and model_digest(copy) == before
    ckpt = torch.load(copy / "model.pt", weights_only=True)
    name = sorted(ckpt["state_dict"])[0]
    ckpt["state_dict"][name] = ckpt["state_dict"][name] + 1.0
    from tmskills.learn.checkpoint import save_checkpoint

    save_checkpoint(copy / "model.pt", ckpt)
    assert model_digest(copy) != before
