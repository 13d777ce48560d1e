"""A training run's folder: one writer at a time, and replaced only by a run that succeeded.

A run (``model.pt``, ``history.csv``, ``loss.png``) is built in a hidden staging folder
inside the run folder and moved into place file by file when training has ended well
(``model.pt`` last: the file that matters is the new one only once the rest is too). So a
training that fails for any reason -- a mistyped or damaged ``--data``, NaN labels, a loss
that diverges, Ctrl-C -- leaves the run that was there, calibration and all, as it was.
``--overwrite`` only permits the replacement; it no longer clears the folder first. The folder
is locked like a dataset (:func:`tmskills.io.exclusive_folder`): a second ``tmskills train``
into it is refused at once instead of both reporting success while one run survives.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path

from tmskills.errors import UserError
from tmskills.io import check_writable, exclusive_folder

RUN_FILES = ("model.pt", "history.csv", "loss.png")  # what a training run writes
LOCK = ".train.lock"
STAGING = ".train-staging"


class TrainingFailed(UserError):
    """Training ran but ended badly (diverged, learned nothing); ``keep`` says whether the
    best checkpoint so far is still worth keeping (better than the untrained network)."""

    def __init__(self, reason: str, keep: bool):
        super().__init__(reason)
        self.reason, self.keep = reason, keep


def existing_run(out: Path) -> list[str]:
    return [name for name in RUN_FILES if (out / name).exists()]


def check_run_folder(out_dir, overwrite: bool = False) -> Path:
    """The run folder, checked before any work (nothing is written): a folder holding a run
    is refused unless ``overwrite``."""
    out = check_writable("the run folder (--out)", out_dir, directory=True)
    existing = existing_run(out)
    if existing and not overwrite:
        raise UserError(
            f"{out} already holds a training run ({', '.join(existing)}); pass "
            f"--overwrite to replace it, or choose another --out"
        )
    return out


@contextmanager
def staged_run(out_dir, overwrite: bool = False):
    """Lock ``out_dir``, yield an empty staging folder to write the run into, and move the run
    into place when the block ends without an error.

    A :class:`TrainingFailed` with ``keep`` moves the best checkpoint into a folder that held
    no run (a long training that diverged late keeps its good epochs) but never over an
    existing run; the error then says where things stand. Any other error discards the stage.
    """
    out = check_run_folder(out_dir, overwrite)
    with exclusive_folder(out, LOCK, "tmskills train"):
        check_run_folder(out, overwrite)  # again, locked: another run may have ended meanwhile
        had_run = bool(existing_run(out))
        stage = out / STAGING
        shutil.rmtree(stage, ignore_errors=True)  # a killed run's: ours, and we hold the lock
        stage.mkdir()
        try:
            yield stage
            _commit(stage, out)
        except TrainingFailed as exc:
            kept = exc.keep and not had_run and (stage / "model.pt").exists()
            if kept:
                _commit(stage, out)
            outcome = (
                f"the best model so far is in {out}"
                if kept
                else f"the run in {out} was left as it was"
                if had_run
                else "nothing was saved"
            )
            raise UserError(f"{exc.reason}; {outcome}") from None
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def _commit(stage: Path, out: Path) -> None:
    """Move the staged run over the old one (each file atomically, ``model.pt`` last)."""
    for name in sorted(RUN_FILES, key=lambda name: name == "model.pt"):
        if (stage / name).exists():
            os.replace(stage / name, out / name)
        else:
            (out / name).unlink(missing_ok=True)  # not part of the new run: no stale file beside it
