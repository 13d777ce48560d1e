"""The command line's error boundary (tmskills.cli) and the one range check (tmskills.limits).

A user's mistake is one line and exit status 2; a bug inside the library keeps its
traceback, so it cannot pass for a user error.
"""

import math

import pytest

from tmskills import cli
from tmskills.errors import UserError
from tmskills.limits import check_int, check_range


@pytest.mark.parametrize(
    "argv, words",
    [
        (["rollout", "--tank-energy", "nan"], "--tank-energy"),
        (["rollout", "--speed", "0"], "--speed"),
        (["rollout", "--force", "-5"], "--force"),
        (["plan", "--duration", "1e9", "--out", "x.csv"], "--duration"),
        (["heatmap", "--model", "m", "--skills-per-point", "0"], "--skills-per-point"),
        (["safety", "--model", "m", "--margin", "nan"], "--margin"),
        (["collect", "--force", "1", "2", "3"], "LOW HIGH"),
        (["train", "--data", "d", "--kernel-size", "0"], "kernel_size"),
        (["train", "--data", "d", "--dropout", "nan"], "dropout"),
        (["train", "--data", "d", "--dilations", "0"], "dilations"),
        (["evaluate", "--model", "m", "--data", "d", "--finetune-epochs", "0"], "--finetune-epochs"),
        (["demo", "--epochs", "0"], "--epochs"),
        (["train", "--data", "d", "--device", "cuda"], "cuda"),
        (["train", "--data", "d", "--decoder-hidden", "0"], "decoder_hidden"),
        (["heatmap", "--model", "m", "--duration", "1e9"], "--duration"),
        (["heatmap", "--model", "m", "--skills-per-point", "1000000"], "--skills-per-point"),
        (["heatmap", "--model", "m", "--force", "nan"], "--force"),
        (["heatmap", "--model", "m", "--force", "-5"], "--force"),
        (["rollout", "--tank-energy", "inf"], "--tank-energy"),
        (["evaluate", "--model", "m", "--data", "d", "--finetune-epochs", "-1"], "--finetune-epochs"),
        # Seeds numpy or torch cannot take, and counts that would run for days without a word.
        (["plan", "--seed", "-1", "--out", "x.csv"], "--seed"),
        (["plan", "--count", "1000000", "--out", "d/"], "--count"),
        (["heatmap", "--model", "m", "--seed", "-1"], "--seed"),
        (["train", "--data", "d", "--seed", "18446744073709551616"], "seed"),
        (["train", "--data", "d", "--epochs", "1000000000"], "epochs"),
        (["train", "--data", "d", "--lr", "0"], "lr"),
        (["evaluate", "--model", "m", "--data", "d", "--finetune-epochs", "1000000000"], "--finetune-epochs"),
        (["demo", "--epochs", "1000000000000"], "--epochs"),
        (["collect", "--skills-per-pattern", "1000000"], "skills"),
        (["collect", "--duration", "40"], "episode"),
        (["collect", "--tank-energy", "1e308"], "--tank-energy"),
        (["collect", "--out", ""], "--out"),
        (["train", "--data", "d", "--out", ""], "--out"),
        (["rollout", "--tank-energy", "1e308"], "--tank-energy"),
        (["safety", "--model", "m", "--margin", "1e308"], "--margin"),
        (["safety", "--model", "m", "--seeds", "1000000"], "--seeds"),
    ],
)
def test_bad_numbers_are_one_line_and_exit_2(capsys, argv, words):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err


def test_a_missing_file_is_named_in_one_line(capsys, tmp_path):
    missing = tmp_path / "nope.csv"
    assert cli.main(["rollout", "--skill", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


@pytest.mark.parametrize(
    "command", [["calibrate", "--data", "d"], ["evaluate", "--data", "d"], ["heatmap"], ["safety"]]
)
def test_every_command_that_reads_a_model_says_the_same_line_when_it_is_missing(capsys, tmp_path, command):
    run = tmp_path / "run"
    run.mkdir()
    extra = ["--out", str(tmp_path / "map.png")] if command == ["heatmap"] else []
    assert cli.main([command[0], "--model", str(run), *command[1:], *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"tmskills {command[0]}: error: no trained model at {run / 'model.pt'} (run `tmskills train` first)")


def test_a_bug_inside_the_library_keeps_its_traceback(monkeypatch):
    """A KeyError or ValueError that is not a UserError is not the user's fault: it propagates."""

    def broken(args):
        raise KeyError("internal")

    monkeypatch.setattr("tmskills.commands.rollout.run", broken)
    with pytest.raises(KeyError):
        cli.main(["rollout"])

    def also_broken(args):
        raise ValueError("shape mismatch deep inside")

    monkeypatch.setattr("tmskills.commands.rollout.run", also_broken)
    with pytest.raises(ValueError, match="deep inside"):
        cli.main(["rollout"])


def test_debug_shows_the_traceback_of_user_errors(monkeypatch):
    with pytest.raises(UserError, match="--tank-energy"):
        cli.main(["--debug", "rollout", "--tank-energy", "-1"])
    monkeypatch.setenv("TMSKILLS_DEBUG", "1")
    with pytest.raises(UserError):
        cli.main(["rollout", "--tank-energy", "-1"])


def test_check_range_refuses_nan_inf_and_out_of_range_with_the_name():
    assert check_range("x", "2.5", 0, 5) == 2.5
    for bad in (math.nan, math.inf, -1.0, 6.0, "abc", None):
        with pytest.raises(UserError, match="^x must be"):
            check_range("x", bad, 0, 5)
    with pytest.raises(UserError, match=r"\(0, 1\]"):
        check_range("x", 0.0, 0, 1, low_open=True)
    assert check_int("n", 3, 1) == 3
    for bad in (0, 1.5, True, "3"):
        with pytest.raises(UserError):
            check_int("n", bad, 1)


def test_an_output_path_that_is_a_folder_is_refused_before_any_work(capsys, tmp_path):
    assert cli.main(["rollout", "--plot", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert cli.main(["train", "--data", "nowhere", "--out", str(tmp_path / "file")]) == 2
    assert "is a file" in capsys.readouterr().err


def test_a_csv_saved_with_a_byte_order_mark_loads(tmp_path):
    """Spreadsheet programs write a UTF-8 BOM; it is not part of the first column's name."""
    from tmskills.skills.csv_io import load_skill_csv, save_skill_csv
    from tmskills.skills.planner import line_across_centre

    path = save_skill_csv(line_across_centre("planar", length_m=0.1), tmp_path / "s.csv")
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert len(load_skill_csv(path, surface="planar")) > 10


@pytest.mark.parametrize(
    "address, env, words",
    [
        ("bogus", None, "give auto or HOST:PORT"),
        (None, "garbage:1", "no Ray cluster answers at garbage:1 (RAY_ADDRESS)"),
        ("127.0.0.1:1", None, "no Ray cluster answers at 127.0.0.1:1 (--address)"),
    ],
)
def test_a_ray_address_that_does_not_answer_is_one_line_within_seconds(
    capsys, monkeypatch, tmp_path, address, env, words
):
    """Ray itself retries a dead address for minutes (RAY_ADDRESS=garbage:1 never returned)."""
    pytest.importorskip("ray")
    if env is None:
        monkeypatch.delenv("RAY_ADDRESS", raising=False)
    else:
        monkeypatch.setenv("RAY_ADDRESS", env)
    argv = ["collect", "--backend", "ray", "--out", str(tmp_path / "d")]
    assert cli.main(argv + (["--address", address] if address else [])) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err
