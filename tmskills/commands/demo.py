"""The whole method on a small scale: collect, train, evaluate, safety, heat map, pictures."""

from __future__ import annotations

import argparse
import time

from tmskills.io import check_writable
from tmskills.limits import MAX_EPOCHS, check_int

HELP = "run the whole pipeline on a small dataset and say where everything was written"
DEMO_ORDINARY = 8  # ordinary wipes of the safety experiments: the demo's curved test skills at mu = 0.4


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="runs/demo", help="folder for everything (default runs/demo)")
    p.add_argument("--epochs", type=int, default=20, help="training epochs (default 20)")
    p.add_argument("--seeds", type=int, default=2, help="seeds of the safety experiments (default 2)")


def run(args: argparse.Namespace) -> int:
    from tmskills.cli import main

    check_int("--epochs", args.epochs, 1, MAX_EPOCHS)  # before minutes of collecting, not after
    check_int("--seeds", args.seeds, 1, 100)
    out = check_writable("--out", args.out, directory=True)
    data, model = out / "data", out / "tcn"
    stages = [
        ("collect a small dataset", ["collect", "--preset", "demo", "--out", str(data), "--resume"]),
        (
            "train the TCN",
            ["train", "--data", str(data), "--out", str(model), "--epochs", str(args.epochs), "--overwrite"],
        ),
        ("evaluate (Tables 1 and 2)", ["evaluate", "--model", str(model), "--data", str(data)]),
        # The demo's val split is small: calibrate on the val skills of every friction.
        ("calibrate the margin", ["calibrate", "--model", str(model), "--data", str(data), "--all-frictions"]),
        (
            "safety experiments",
            [
                "safety",
                "--model",
                str(model),
                "--data",
                str(data),
                "--seeds",
                str(args.seeds),
                "--ordinary",
                str(DEMO_ORDINARY),
                "--noise",
                "--latency",
            ],
        ),
        (
            "energy heat map",
            ["heatmap", "--model", str(model), "--surface", "curved", "--out", str(out / "heatmap.png")],
        ),
        ("one wipe, plotted", ["rollout", "--surface", "curved", "--plot", str(out / "wipe.png")]),
    ]
    timings = []
    for number, (title, argv) in enumerate(stages, 1):
        print(f"\n=== [{number}/{len(stages)}] {title}: tmskills {' '.join(argv)}", flush=True)
        started = time.perf_counter()
        status = main(argv)
        timings.append((title, time.perf_counter() - started))
        if status:
            print(f"demo stopped: stage '{title}' failed with status {status}")
            return status
    print("\n=== demo finished")
    for title, seconds in timings:
        print(f"  {title:<28} {seconds:7.1f} s")
    print(f"\nwritten under {out}/:")
    for path in sorted(
        p for p in out.rglob("*") if p.is_file() and "shards" not in p.parts and not p.name.startswith(".")
    ):
        print(f"  {path}")
    shards = data / "shards"
    print(
        f"  {shards}/ ({len(list(shards.glob('*.parquet')))} Parquet shards, "
        f"{len(list(shards.glob('*.json')))} shard summaries .json)"
    )
    hidden = sorted(p for p in out.rglob(".*") if p.is_file())
    for path in hidden:  # a crashed stage's lock or temporary: say so rather than hide it
        print(f"  {path} (left by an interrupted write)")
    return 0
