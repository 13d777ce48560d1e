"""Loss curves of several training runs in one picture (their ``history.csv``).

python scripts/plot_loss.py runs/tcn runs/tcn_paper --out docs/img/loss_default.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from tmskills.learn.train import plot_loss_curves


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="training run folders (each holds history.csv)")
    p.add_argument("--out", default="loss.png", help="PNG path")
    args = p.parse_args(argv)
    histories = {}
    for run in args.runs:
        path = Path(run) / "history.csv"
        if not path.exists():
            raise SystemExit(f"error: {path} not found; is {run} a training run?")
        histories[Path(run).name] = pd.read_csv(path)
    print(f"wrote {plot_loss_curves(histories, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
