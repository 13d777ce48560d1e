"""The safety targets on a robot's protocol: a model's learned schedule against the scalar
200 J tank on a record's test plans, and the contact-loss run off the box's edge.

    python scripts/franka_safety.py --model runs/tcn_fr3 --data runs/robot_sim/data \
        [--split test] [--limit N] [--out runs/franka_safety]

Every run is one ``tmskills franka --sim ... --json`` command, each on a fresh franky-sim in
its own process, so every figure is what a user's command prints:
- for each plan of ``--split`` (the CSVs the record keeps under ``plans/``): the learned
  schedule (``--model``, its stored calibration's margin) and the 200 J tank; per run the share
  of the contact phase's 1 kHz ticks with the valve shut (``valve_shut_ratio``, as the
  simulator's safety experiments count it), the force RMSE, completion, and how it ended;
- the edge: the planar line across the box's centre with the box cut at y = 0.03 m and a board
  12 cm below (franka.md, *the contact-loss experiment*), under the learned schedule with the
  contact watch: how far the pad went beyond its plan, and whether it reached the board.

Prints the per-run table and the three target figures (shut share ≤ 1 %, force RMSE ≤ 1.1× the
200 J tank's, contact loss ≤ 1 cm beyond the plan with no hit); ``--out`` keeps every summary
(``franka_safety.json``), written after each run: run again and an interrupted call goes on
where it stopped.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

EDGE_SCENE = ["--box-centre", "0.52,-0.085", "--box-size", "0.4,0.23", "--board-drop", "0.12"]
BOARD_DROP_M = 0.12
PAD_TRAVEL_M = 0.01  # the pad's spring travel: deeper than this beyond the plan is a fall


def tmskills_command() -> list[str]:
    """The ``tmskills`` entry point of this interpreter's environment."""
    beside = Path(sys.executable).with_name("tmskills")
    found = str(beside) if beside.exists() else shutil.which("tmskills")
    if found is None:
        sys.exit("franka_safety.py: no `tmskills` command beside this Python or on PATH (pip install -e .)")
    return [found]


def run_franka(args: list[str]) -> dict:
    """One ``tmskills franka --sim ... --json`` run; its summary, with the exit status. A
    fresh franky-sim's first motion can time out on a loaded machine: tried twice more."""
    for _attempt in range(3):
        done = subprocess.run([*tmskills_command(), "franka", "--sim", *args, "--json"], capture_output=True, text=True)
        if "UDP receive: Timeout" not in done.stderr:
            break
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if not lines:
        tail = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise SystemExit(f"franka_safety.py: `tmskills franka {' '.join(args)}` printed no summary: {tail}")
    summary = json.loads(lines[-1])
    summary["exit_status"] = done.returncode
    return summary


def earlier_runs(store: Path, identity: dict) -> dict:
    """The runs an interrupted call of the same model, record and split already did."""
    if not store.exists():
        return {}
    old = json.loads(store.read_text())
    if any(old.get(key) != value for key, value in identity.items()):
        return {}
    return {(r["plan"], r["budget"]): r for r in old.get("runs", [])}


def test_plans(data: Path, split: str) -> list[Path]:
    """The plan CSVs of the record's runs in ``split``, in the record's order."""
    manifest = json.loads((data / "manifest.json").read_text())
    runs = [run for run in manifest.get("runs", []) if run.get("split") == split]
    if not runs:
        sys.exit(f"franka_safety.py: {data} has no {split!r} runs")
    plans = []
    for run in runs:
        plan = run.get("plan") or {}
        if "csv" not in plan:
            sys.exit(f"franka_safety.py: run {run.get('skill_id')} of {data} keeps no plan CSV (an older record)")
        plans.append(data / "plans" / plan["csv"])
    return plans


def edge_line(out: Path) -> Path:
    """The planar line across the box's centre (5 N, 5 cm/s, 20 cm) as a CSV."""
    from tmskills.skills.csv_io import save_skill_csv
    from tmskills.skills.planner import line_across_centre

    return Path(save_skill_csv(line_across_centre("planar"), out / "edge_line.csv"))


def row(name: str, budget: str, s: dict) -> str:
    shut = s.get("valve_shut_ratio")
    rmse = s.get("force_rmse")
    return (
        f"| {name} | {budget} | {'–' if shut is None else f'{100 * shut:.2f}'} | "
        f"{'–' if rmse is None else f'{rmse:.3f}'} | {s['completed']:.2f} | {s['ended_by']} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="the (adapted, calibrated) training run")
    parser.add_argument("--data", required=True, type=Path, help="a robot record with plans/ (tmskills franka collect)")
    parser.add_argument("--split", default="test", help="whose plans to run (default test)")
    parser.add_argument("--limit", type=int, default=None, help="only the first N plans")
    parser.add_argument("--tank-energy", type=float, default=200.0, help="the scalar baseline's tank, J")
    parser.add_argument("--out", type=Path, default=Path("runs/franka_safety"))
    args = parser.parse_args()
    if args.limit is not None and args.limit <= 0:
        parser.error("--limit must be positive")
    args.out.mkdir(parents=True, exist_ok=True)
    plans = test_plans(args.data, args.split)[: args.limit]
    identity = {"model": args.model, "data": str(args.data), "split": args.split, "tank_energy": args.tank_energy}
    results: dict = {**identity, "runs": []}
    store = args.out / "franka_safety.json"
    done = earlier_runs(store, identity)

    print("| plan | budget | valve shut, % of contact-phase ticks | force RMSE N | completed | ended by |")
    print("|---|---|---|---|---|---|")
    for plan in plans:
        scalar_tank = ["--tank-energy", str(args.tank_energy)]
        for budget, flags in (("learned", ["--model", args.model]), (f"{args.tank_energy:g} J", scalar_tank)):
            s = done.get((plan.stem, budget)) or run_franka(["--skill", str(plan), *flags])
            results["runs"].append({**s, "plan": plan.stem, "budget": budget})
            store.write_text(json.dumps(results, indent=1))
            print(row(plan.stem, budget, s), flush=True)

    edge = run_franka(["--skill", str(edge_line(args.out)), "--model", args.model, *EDGE_SCENE])
    results["edge"] = edge
    store.write_text(json.dumps(results, indent=1))

    learned = [r for r in results["runs"] if r["budget"] == "learned"]
    scalar = [r for r in results["runs"] if r["budget"] != "learned"]
    shut = max(r["valve_shut_ratio"] for r in learned)
    mean_shut = sum(r["valve_shut_ratio"] for r in learned) / len(learned)
    pairs = zip(learned, scalar, strict=True)
    ratios = [a["force_rmse"] / b["force_rmse"] for a, b in pairs if a["force_rmse"] and b["force_rmse"]]
    deepest = edge["deepest_beyond_plan_m"]
    hit = deepest >= BOARD_DROP_M
    results["targets"] = {
        "valve_shut_ratio_max": shut,
        "valve_shut_ratio_mean": mean_shut,
        "force_rmse_ratio_mean": sum(ratios) / len(ratios),
        "force_rmse_ratio_max": max(ratios),
        "edge_deepest_beyond_plan_m": deepest,
        "edge_halted": edge["halted"],
        "edge_hit_board": hit,
    }
    store.write_text(json.dumps(results, indent=1))
    print(
        f"\nlearned schedule (margin {learned[0].get('margin')}, {learned[0].get('margin_source')}): valve shut on "
        f"{100 * mean_shut:.2f} % of a run's contact-phase ticks on average, at most {100 * shut:.2f} % (target ≤ 1 %)"
    )
    print(
        f"force RMSE, learned / {args.tank_energy:g} J tank: mean {results['targets']['force_rmse_ratio_mean']:.3f}, "
        f"at most {results['targets']['force_rmse_ratio_max']:.3f} (target ≤ 1.1)"
    )
    ended = f"halted at {edge['halted_at_s']:.3f} s" if edge["halted"] else "not halted"
    print(
        f"off the edge: {ended}, "
        f"{100 * deepest:.2f} cm beyond the plan (target ≤ {100 * PAD_TRAVEL_M:.0f} cm), "
        f"{'hit the board' if hit else 'no hit'}"
    )
    print(f"wrote {store}")


if __name__ == "__main__":
    main()
