"""Config files are input like flags (tmskills.settings): a wrong type, an unknown key at any
level or a value out of range is one line naming the file and the key, exit status 2, before
any work; nothing is coerced."""

import os
from pathlib import Path

import pytest

from tmskills import cli
from tmskills.data.config import CollectConfig, SurfacePlan, load_config
from tmskills.errors import UserError
from tmskills.learn.train import TrainConfig
from tmskills.settings import check_value

ROOT = Path(__file__).resolve().parents[1]
COLLECT = (ROOT / "configs" / "collect.toml").read_text()
TRAIN = (ROOT / "configs" / "train.toml").read_text()


def _edited(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


# One changed line of configs/collect.toml each: (old, new, the key the message names).
COLLECT_CASES = [
    ("frictions = [0.4, 0.3, 0.5]", "frictions = 0.4", "frictions"),
    ("shard_size = 8 ", "shard_size = 8.0 ", "shard_size"),
    ("seed = 0 ", "seed = 0.0 ", "seed"),
    ("val_fraction = 0.15", 'val_fraction = "0.15"', "val_fraction"),
    ("scan_noise_m = 0.0005", 'scan_noise_m = "0.0005"', "scan_noise_m"),
    ('out = "data/default"', "out = 5", "out"),
    ("min_contact_ratio = 0.9", "min_contact_ratio = true", "min_contact_ratio"),
    ("tank_energy_j = 200.0", 'tank_energy_j = "200"', "tank_energy_j"),
    ("tank_energy_j = 200.0", "tank_energy_j = 1e308", "tank_energy_j"),
    ("force_n = [3.0, 8.0]", "force_n = [3.0, 8.0, 9.0]", "force_n"),
    ("patterns = [", "patterns = [5, ", "patterns[0]"),
    (
        "[surfaces.curved]\nskills_per_pattern = 300",
        "[surfaces.curved]\nskills_per_pattern = 3e2",
        "surfaces.curved.skills_per_pattern",
    ),
    ('split = "train_val_test"', 'split = "train_val_test"\nsplt = "train"', "splt"),
    ("[surfaces.curved]", "[surfaces.curved]\nspeed_m_s = 0.1", "speed_m_s"),
    ("[presets.quick]               # tests", "[presets.quick]\nshard_size = 4\n#", "shard_size"),
    ("skills_per_pattern = { curved = 3,", "skills_per_pattern = { kitchen = 3, curved = 3,", "kitchen"),
    (
        "[surfaces.curved]\nskills_per_pattern = 300",
        "[surfaces.curved]\nskills_per_pattern = 300000",
        "skills",
    ),  # 2.4 million skills planned
    ("duration_s = [4.0, 8.0]", "duration_s = [4.0, 40.0]", "duration_s"),  # outlasts the episode
    ('out = "data/default"', 'out = ""', "out"),
]


@pytest.mark.parametrize("old, new, key", COLLECT_CASES, ids=[c[1].splitlines()[-1] for c in COLLECT_CASES])
def test_a_bad_collect_config_line_is_one_line_naming_the_file_and_the_key(tmp_path, capsys, old, new, key):
    path = tmp_path / "collect.toml"
    path.write_text(_edited(COLLECT, old, new))
    # Were it accepted, the collection would plan nothing (the file is checked on its own).
    assert (
        cli.main(
            [
                "collect",
                "--config",
                str(path),
                "--out",
                str(tmp_path / "data"),
                "--surfaces",
                "planar",
                "--skills-per-pattern",
                "0",
            ]
        )
        == 2
    )
    err = _one_line(capsys)
    assert str(path) in err and key in err
    assert not (tmp_path / "data").exists()  # refused before anything was written


TRAIN_CASES = [
    ("epochs = 17", "epochs = 1.0", "epochs"),
    ("window = 100 ", "window = 1e9 ", "window"),
    ("window = 100 ", "window = 1000000000 ", "window"),
    ("filters = 48 ", "filters = 8.0 ", "filters"),
    ("lr = 2e-3 ", 'lr = "0.001" ', "lr"),
    ("lr = 2e-3 ", "lr = 0.0 ", "lr"),
    ("dropout = 0.05\ndecoder_hidden = 64      #", 'dropout = "0.1"\ndecoder_hidden = 64      #', "dropout"),
    ("friction_input = false", 'friction_input = "yes"', "friction_input"),
    ("seed = 0", "seed = 18446744073709551616", "seed"),
    ("[presets.paper]", "[presets.other]\nfilterz = 3\n[presets.paper]", "filterz"),  # an unused preset
    ('[presets.paper]\nmodel = "tcn"', "[presets.paper]\nmodel = 5", "presets.paper.model"),
]


@pytest.mark.parametrize("old, new, key", TRAIN_CASES, ids=[c[1].splitlines()[-1] for c in TRAIN_CASES])
def test_a_bad_train_config_line_is_one_line_naming_the_file_and_the_key(tmp_path, capsys, old, new, key):
    path = tmp_path / "train.toml"
    path.write_text(_edited(TRAIN, old, new))
    assert (
        cli.main(["train", "--data", str(tmp_path / "nowhere"), "--config", str(path), "--out", str(tmp_path / "run")])
        == 2
    )
    err = _one_line(capsys)
    assert str(path) in err and key in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "command, text, key",
    [
        (["train", "--data", "d", "--preset", "paper"], TRAIN.split("[presets.paper]")[0] + "presets = 5\n", "presets"),
        (
            ["train", "--data", "d", "--preset", "paper"],
            TRAIN.split("[presets.paper]")[0] + "[presets]\npaper = 5\n",
            "presets.paper",
        ),
        (["collect"], COLLECT.split("[surfaces.curved]")[0] + "surfaces = 5\n", "surfaces"),
        (["collect"], COLLECT.split("[surfaces.curved]")[0] + "[surfaces]\ncurved = 300\n", "surfaces.curved"),
        (["collect", "--quick"], "presets = 5\n" + COLLECT.split("# Presets")[0], "presets"),
    ],
)
def test_a_scalar_where_a_table_belongs_is_one_line(tmp_path, capsys, command, text, key):
    path = tmp_path / "config.toml"
    path.write_text(text)
    assert cli.main([*command, "--config", str(path), "--out", str(tmp_path / "out")]) == 2
    err = _one_line(capsys)
    assert str(path) in err and f"{key} must be a table" in err


@pytest.mark.parametrize("command", [["collect"], ["train", "--data", "d"]])
@pytest.mark.parametrize("payload", [os.urandom(256) + b"\xff", b"[unclosed\n", b"seed = 1\nseed = 2\n"])
def test_a_binary_empty_or_broken_config_file_is_one_line(tmp_path, capsys, command, payload):
    path = tmp_path / "config.toml"
    path.write_bytes(payload)
    status = cli.main([*command, "--config", str(path), "--out", str(tmp_path / "out")])
    assert status == 2 and str(path) in _one_line(capsys)


@pytest.mark.parametrize("command", [["collect"], ["train", "--data", "d"]])
@pytest.mark.parametrize("nested", ["x = " + "[" * 1000 + "]" * 1000, "x = " + "{a = " * 1000 + "1" + "}" * 1000])
def test_a_config_nested_a_thousand_levels_deep_is_one_line(tmp_path, capsys, command, nested):
    """tomllib parses nested arrays and inline tables recursively: its RecursionError is the
    file's fault, one line naming it, not a traceback."""
    path = tmp_path / "config.toml"
    path.write_text(nested + "\n")
    status = cli.main([*command, "--config", str(path), "--out", str(tmp_path / "out")])
    assert status == 2 and "nested too deeply" in _one_line(capsys)
    assert not (tmp_path / "out").exists()


def test_the_shipped_configs_and_presets_load_as_before():
    """The schema accepts every file the project ships, with every preset."""
    for preset in (None, "quick", "demo"):
        load_config(ROOT / "configs" / "collect.toml", preset=preset)
    for preset in (None, "paper"):
        TrainConfig.load(ROOT / "configs" / "train.toml", preset=preset)


@pytest.mark.parametrize(
    "value, hint, words",
    [
        (True, int, "whole number, got boolean true"),
        (1.0, int, "got number 1.0"),
        ("200", float, "got string '200'"),
        ([1, "2"], tuple[int, ...], "x[1] must be a whole number"),
        ({"a": 1}, float, "got a table"),
        (5, dict[str, int], "must be a table"),
    ],
)
def test_no_value_is_coerced_to_its_fields_type(value, hint, words):
    with pytest.raises(UserError, match="^x") as info:
        check_value("x", value, hint)
    assert words in str(info.value)
    check_value("x", 200, float)  # TOML writes a whole number for 200.0: that is a number


def test_the_same_checks_hold_for_configs_built_in_python():
    plan = {"planar": SurfacePlan(1, "train_val_test")}
    for bad in (
        dict(seed=0.0),
        dict(tank_energy_j="200"),
        dict(min_contact_ratio=True),
        dict(out=""),
        dict(shard_size=8.0),
        dict(surfaces={"planar": SurfacePlan(1.0, "train")}),
    ):
        with pytest.raises(UserError):
            CollectConfig(**{"surfaces": plan, **bad}).validate()
    for bad in (dict(epochs=1.0), dict(lr="0.001"), dict(friction_input="yes"), dict(lr=0.0)):
        with pytest.raises(UserError):
            TrainConfig(**bad)


@pytest.mark.parametrize(
    "override",
    [
        dict(frictions=0.4),
        dict(frictions=("0.4",)),
        dict(patterns="line"),
        dict(force_n="3"),
        dict(speed_m_s=(0.02, "0.08")),
        dict(duration_s=(4.0, 5.0, 6.0)),
    ],
)
def test_an_override_of_the_wrong_type_is_refused_not_a_traceback(override):
    """load_config's overrides (the flags, or a caller in Python) get the file's type checks."""
    with pytest.raises(UserError, match=next(iter(override))):
        load_config(ROOT / "configs" / "collect.toml", **override)


def test_a_whole_number_friction_is_the_same_config_as_its_float():
    path = ROOT / "configs" / "collect.toml"
    assert load_config(path, frictions=(1,)).data_hash() == load_config(path, frictions=(1.0,)).data_hash()
