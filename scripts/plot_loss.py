"""Loss curves of several training runs in one picture (their ``history.csv``).

    python scripts/plot_loss.py runs/tcn runs/tcn_paper --out docs/img/loss_default.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from tmskills.io import atomic_write


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="training run folders (each holds history.csv)")
    p.add_argument("--out", default="loss.png", help="PNG path")
    args = p.parse_args(argv)

    from matplotlib.figure import Figure  # no pyplot: no global backend state

    fig = Figure(figsize=(6, 3.4), layout="constrained")
    ax = fig.subplots()
    for i, run in enumerate(args.runs):
        path = Path(run) / "history.csv"
        if not path.exists():
            raise SystemExit(f"error: {path} not found; is {run} a training run?")
        history = pd.read_csv(path)
        ax.plot(history["epoch"], history["train_loss"], color=f"C{i}", ls="--", lw=1,
                label=f"{Path(run).name}: train")
        ax.plot(history["epoch"], history["val_loss"], color=f"C{i}", marker="o", ms=3,
                label=f"{Path(run).name}: validation")
    ax.set(xlabel="epoch", ylabel="loss (MAPE of P + 3, %)", yscale="log")
    ax.legend(fontsize=7)
    atomic_write(args.out, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
