"""What a plan-conditioned correction cannot see: a robot's power against the adapted estimate.

    python scripts/plot_plant_lag.py --model runs/tcn_varied_fr3_cal3_scale --data runs/robot_sim/data \
        --skills franka-planar-mu0.40-zigzag-10003 franka-planar-mu0.40-spiral-10000 --out docs/img/fr3_lag.png

Per skill two panels: the recorded power (the label) beside the model's prediction (with its
plant layer, if it has one), and the planned tool velocity ``vd_x``, ``vd_y`` beside the
measured ``v_x``, ``v_y`` of the record: where the robot lags the plan or sticks, the power
follows the robot, not the plan.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from tmskills.data import load_dataset
from tmskills.errors import UserError
from tmskills.io import atomic_write
from tmskills.learn.evaluate import load_estimator


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--skills", nargs="+", required=True)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    est = load_estimator(args.model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df = load_dataset(args.data)
    missing = [s for s in args.skills if s not in set(df["skill_id"])]
    if missing:
        raise UserError(f"--skills: {', '.join(missing)} not in --data {args.data}")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 2.6 * len(args.skills)), layout="constrained")
    axes = fig.subplots(2 * len(args.skills), 1, sharex=False)
    layer = est.plant_layer
    name = "estimate" if layer is None else f"estimate (plant layer {layer.form})"
    for i, sid in enumerate(args.skills):
        rows = df[df["skill_id"] == sid].sort_values("t_s")
        pred = est.predict_power_frame(rows)
        top, bottom = axes[2 * i], axes[2 * i + 1]
        top.plot(rows["t_s"], rows["power_w"], lw=0.8, label="recorded power")
        top.plot(rows["t_s"], pred, lw=0.9, label=name)
        top.set(ylabel="W", title=sid)
        top.legend(fontsize=7)
        for col, style, colour in (("vd_x", "-", "C0"), ("v_x", ":", "C0"), ("vd_y", "-", "C2"), ("v_y", ":", "C2")):
            label = f"{col} (planned)" if col.startswith("vd") else f"{col} (measured)"
            bottom.plot(rows["t_s"], rows[col], ls=style, lw=1.1, color=colour, label=label)
        bottom.set(ylabel="m/s", xlabel="t (s)")
        bottom.legend(fontsize=7, ncol=4)
    atomic_write(args.out, lambda tmp: fig.savefig(tmp, format="png", dpi=90))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except UserError as exc:
        print(f"plot_plant_lag.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
