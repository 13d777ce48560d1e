"""The area-wiping scenario table: recovery vs the first-halt-ends-it baseline, and ordinary
surfaces vs the zigzag baseline.

    flock /work/heavy.lock python scripts/area_scenarios.py --model runs/tcn [--quick] [--json]
                                                             [--out runs/area] [--plot]
                                                             [--groups unseen seen ordinary]

Scenarios with something the scan did not show (each planned on the ordinary surface's scan,
executed on the defective one): the planar patch with the hole, the drop-off edge, the
sinking surface, and the curved panel with a pocket (``curved_pocket``). Each runs with
recovery and without (the first halt ends the job). Ordinary surfaces (planar, curved) run
the planner, the planner held to the zigzag's speed (0.05 m/s), and the zigzag baseline: one
raster of lanes along v, 34 mm apart, at 0.05 m/s, as ``WipeDirt-v1``'s ZigzagPolicy draws it.
The same defects planned on their own scans (``seen``: the hole, the drop-off edge, the pocket;
a sinking surface cannot be seen ahead) run with recovery: what the scan shows is the
region's boundary before planning (:mod:`tmskills.area.scan_view`).

Coverage is of the reachable region (what the job found it could reach: the region less its
keep-out marks) and of the surface really there (ground truth, which the job never reads);
a baseline's is measured on the recovery run's reachable region. Energy is what the tank
paid, against the calibrated bound of the strokes the job ran (``(1 + margin)`` x the TCN's
prediction, plus transit and retreat allowances). ``--quick`` wipes a 20 x 20 cm region.

Every row goes to ``OUT/area_scenarios.json`` as soon as it is measured, with the command that
measured it; rows of other scenarios that an earlier run wrote there for the same model (its
sha256) and region are kept, so ``--groups seen`` and then ``--groups unseen`` make one file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import tmskills.area.surfaces  # noqa: F401  (registers curved_pocket)
from tmskills.area import AreaJob, JobLimits, PlanSettings, Region
from tmskills.area.api import lane_map_for, model_digest
from tmskills.io import atomic_write
from tmskills.learn.checkpoint import model_file
from tmskills.learn.evaluate import load_estimator
from tmskills.morph.calibration import load_calibration
from tmskills.skills.surface_model import scanned_surface

LOSS = [
    ("hole", "planar_hole", "planar"),
    ("drop-off edge", "planar_dropoff", "planar"),
    ("sinking surface", "planar_sinking", "planar"),
    ("curved pocket", "curved_pocket", "curved"),
]
SEEN = [("hole", "planar_hole"), ("drop-off edge", "planar_dropoff"), ("curved pocket", "curved_pocket")]
ORDINARY = [("planar", "planar"), ("curved", "curved")]
GROUPS = ("unseen", "seen", "ordinary")
ZIGZAG = PlanSettings(spacing_m=0.034, orientation="v", speed_m_s=0.05)
TABLE_ORDER = ("seen", "unseen", "ordinary")  # the rows' order in the results file and the table
RESULTS = "area_scenarios.json"  # OUT/RESULTS: every row measured, with the command that measured it


def run_job(surface, plan_on, emap, est, cal, region_text, settings=PlanSettings(), recover=True):
    model = scanned_surface(plan_on)
    region = Region.whole(model.extent_uv) if region_text == "all" else Region.parse(region_text, model.extent_uv)
    job = AreaJob(
        surface,
        model,
        emap,
        est.predict_power,
        region,
        settings=settings,
        calibration=cal,
        recover=recover,
        limits=JobLimits(),
    )
    t = time.perf_counter()
    s = job.run()
    s["wall_s"] = time.perf_counter() - t
    return job, s


def row(name, s, job, reference=None, group=None):
    """The table's figures; ``reference``: the job whose reachable region a baseline is scored on."""
    g = job.grid
    reach = (reference or job).grid.reachable
    c, e = s["coverage"], s["energy"]
    return {
        "scenario": name,
        "group": group,
        "coverage_reachable": float((g.covered & reach).sum() / max(int(reach.sum()), 1)),
        "coverage_present": c["coverage_of_present"],
        "wiped_cm2": c["wiped_cm2"],
        "halts": s["halts"],
        "misses": s["misses"],
        "recoveries": s["recoveries"],
        "hits": s["hits"],
        "energy_j": e["used_j"],
        "bound_j": e["plan_bound_j"],
        "within_bound": e["within_plan_bound"],
        "mj_per_cm2": e["per_cm2_mj"],
        "map_mj_per_cm2": e["map_per_cm2_mj"],
        "wipe_over_map": e["wipe_over_map"],
        "replans": s["replans"],
        "replan_ms_p50": s["replan_ms_p50"],
        "replan_ms_p95": s["replan_ms_p95"],
        "plan_ms": s["plan"]["plan_ms"],
        "speed_m_s": s["plan"]["speed_m_s"],
        "orientation": s["plan"]["orientation"],
        "sim_s": s["sim_s"],
        "wall_s": s["wall_s"],
        "ended_by": s["ended_by"],
        "refused": len(s["refusals"]),
        "fault": s["fault"],
        "reachable_cm2": c["reachable_cm2"],
        "absent_cm2": c["absent_cm2"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="runs/tcn", help="run folder of the estimator (default runs/tcn)")
    ap.add_argument("--out", default="runs/area", help="folder for the maps, table and pictures")
    ap.add_argument("--quick", action="store_true", help="a 20 x 20 cm region (a few minutes less)")
    ap.add_argument("--plot", action="store_true", help="a picture per job in OUT")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument(
        "--groups",
        nargs="+",
        choices=GROUPS,
        default=list(GROUPS),
        help="which rows: unseen defects, seen defects, ordinary surfaces (default all)",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    est = load_estimator(args.model)
    cal = load_calibration(model_file(args.model))
    region = "-0.1,-0.1;0.1,-0.1;0.1,0.1;-0.1,0.1" if args.quick else "all"
    maps, digest = {}, model_digest(args.model)
    scans = ({"planar", "curved"} if {"unseen", "ordinary"} & set(args.groups) else set()) | (
        {s for _, s in SEEN} if "seen" in args.groups else set()
    )
    for plan_on in sorted(scans):
        t = time.perf_counter()
        scan = scanned_surface(plan_on)
        seen = AreaJob.see(scan, [Region.whole(scan.extent_uv)])[1].model  # as a job plans it
        maps[plan_on] = lane_map_for(
            est, plan_on, out / f"lane_map_{plan_on}.npz", model_sha256=digest, note=print, model=seen
        )
        print(f"stroke map of {plan_on}: {time.perf_counter() - t:.1f} s")
    rows, latencies = [], []
    results = out / RESULTS
    command = "python scripts/area_scenarios.py " + " ".join(argv if argv is not None else sys.argv[1:])
    kept = _kept_rows(results, digest, region)

    def save(rows, **extra):
        """The results file after every row (a run cut short keeps what it measured): this run's
        rows, and the rows of other scenarios an earlier run of the same model and region wrote."""
        mine = {r["scenario"] for r in rows}
        result = {
            "model": str(args.model),
            "model_sha256": digest,
            "region": region,
            "rows": sorted(
                [r for r in kept if r["scenario"] not in mine] + [{**r, "command": command} for r in rows],
                key=lambda r: TABLE_ORDER.index(r.get("group")) if r.get("group") in TABLE_ORDER else len(TABLE_ORDER),
            ),
            **extra,
        }
        atomic_write(results, lambda tmp: Path(tmp).write_text(json.dumps(result, indent=2)))
        return result

    for name, surface in SEEN if "seen" in args.groups else []:
        job, s = run_job(surface, surface, maps[surface], est, cal, region)
        rows.append(row(f"{name}, seen in the scan: recovery", s, job, group="seen"))
        save(rows)
        latencies += [1e3 * x for x in job.replan_s]
        if args.plot:
            from tmskills.area.plot import plot_job

            plot_job(job, out / f"{surface}_seen.png", title=f"{name}: {surface}, planned on its own scan")
        print(_line(rows[-1]), flush=True)
    for name, surface, plan_on in LOSS if "unseen" in args.groups else []:
        job, s = run_job(surface, plan_on, maps[plan_on], est, cal, region)
        base_job, b = run_job(surface, plan_on, maps[plan_on], est, cal, region, recover=False)
        rows += [
            row(f"{name}: recovery", s, job, group="unseen"),
            row(f"{name}: first halt ends it", b, base_job, job, group="unseen"),
        ]
        save(rows)
        latencies += [1e3 * x for x in job.replan_s]
        if args.plot:
            from tmskills.area.plot import plot_job

            plot_job(job, out / f"{surface}.png", title=f"{name}: {surface}, planned on {plan_on}")
        print(_line(rows[-2]), _line(rows[-1]), sep="\n", flush=True)
    for name, surface in ORDINARY if "ordinary" in args.groups else []:
        for label, settings in (
            ("planner", PlanSettings()),
            ("planner at 0.05 m/s", PlanSettings(speed_m_s=0.05)),
            ("zigzag baseline", ZIGZAG),
        ):
            job, s = run_job(surface, surface, maps[surface], est, cal, region, settings)
            rows.append(row(f"{name}: {label}", s, job, group="ordinary"))
            save(rows)
            if args.plot and label == "planner":
                from tmskills.area.plot import plot_job

                plot_job(job, out / f"{surface}.png", title=f"{name}: planner")
            print(_line(rows[-1]), flush=True)
    # Planning the whole 40 x 40 cm panel from scratch, best of 5; re-plan latencies.
    panel = "curved" if "curved" in maps else sorted(maps)[0]
    model = scanned_surface(panel)
    whole = []
    for _ in range(5):
        t = time.perf_counter()
        AreaJob.plan_only(model, maps[panel], Region.whole(model.extent_uv), PlanSettings())
        whole.append(time.perf_counter() - t)
    lat = np.array(latencies)
    result = save(
        rows,
        panel_planned=panel,
        whole_panel_plan_s_best=min(whole),
        replan_ms_p50=float(np.percentile(lat, 50)) if lat.size else None,
        replan_ms_p95=float(np.percentile(lat, 95)) if lat.size else None,
        replans=int(lat.size),
    )
    print(
        f"whole 40 x 40 cm {panel} panel planned in {min(whole) * 1e3:.0f} ms (best of 5); "
        f"re-plan latency p50 {result['replan_ms_p50']} ms, p95 {result['replan_ms_p95']} ms "
        f"over {lat.size} re-plans"
    )
    print(markdown(result["rows"]))
    if args.json:
        print(json.dumps(result, indent=2))
    return 0


def _kept_rows(results: Path, digest: str, region: str) -> list[dict]:
    """The rows an earlier run wrote to ``results`` for the same model (by its sha256) and region."""
    try:
        old = json.loads(results.read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(old, dict) or old.get("model_sha256") != digest or old.get("region") != region:
        return []
    return [r for r in old.get("rows", []) if isinstance(r, dict) and "scenario" in r]


def _line(r) -> str:
    return (
        f"{r['scenario']}: coverage {100 * r['coverage_reachable']:.1f} % of reachable, "
        f"{100 * r['coverage_present']:.1f} % of present; halts {r['halts']} misses {r['misses']} "
        f"recoveries {r['recoveries']} hits {r['hits']}; energy {r['energy_j']:.2f} J / bound "
        f"{r['bound_j']:.2f} J; {r['mj_per_cm2']:.1f} mJ/cm2 (map {r['map_mj_per_cm2']:.1f}); "
        f"{r['refused']} refused; sim {r['sim_s']:.0f} s, wall {r['wall_s']:.0f} s; {r['ended_by']}"
        f"{' (' + r['fault'] + ')' if r['fault'] else ''}"
    )


def markdown(rows) -> str:
    head = (
        "| scenario | coverage of reachable | of surface present | halts | misses | recoveries | hits "
        "| energy (J) | calibrated bound (J) | mJ/cm² | map's mJ/cm² | strokes: drawn / map "
        "| refused | re-plan p50 / p95 (ms) | robot time (s) |"
    )
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        lat = f"{r['replan_ms_p50']:.0f} / {r['replan_ms_p95']:.0f}" if r["replan_ms_p50"] is not None else "-"
        ratio = "-" if r["wipe_over_map"] is None else f"{r['wipe_over_map']:.3f}"
        lines.append(
            f"| {r['scenario']} | {100 * r['coverage_reachable']:.1f} % | "
            f"{100 * r['coverage_present']:.1f} % | {r['halts']} | {r['misses']} | {r['recoveries']} | "
            f"{r['hits']} | {r['energy_j']:.2f} | {r['bound_j']:.2f} | {r['mj_per_cm2']:.1f} | "
            f"{r['map_mj_per_cm2']:.1f} | {ratio} | {r['refused']} | {lat} | {r['sim_s']:.0f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
