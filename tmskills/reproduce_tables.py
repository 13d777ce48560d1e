"""The docs' generated tables, written from the result files of the commands that made them.

Each ``publish_*`` function reads result files under a root (``runs/tcn/results.json`` of
``tmskills evaluate``, ``runs/area/area_scenarios.json`` of ``scripts/area_scenarios.py``, the
benchmark's JSON), writes its blocks with :func:`tmskills.docs_blocks.write_block` under the
provenance stamp of the dataset and model they came from (:func:`provenance`), and returns
``{block: [figures that moved]}`` for ``tmskills reproduce``'s report. The table formats are the
pages' own; a figure is formatted here and nowhere else.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from tmskills import docs_blocks
from tmskills.errors import UserError

STAMPS = "runs/.reproduce"  # tmskills.reproduce.STATE_DIR: where the collection's stamp says which code made the labels
DATA, MODEL = "data/default", "runs/tcn"
NONE = "–"


def provenance(root: Path, data: str | None = DATA, model: str | None = MODEL) -> dict:
    """The stamp of a block made from ``data`` and ``model`` under ``root``.

    ``labels`` is the label-sources hash the collection's stamp recorded when its dataset is
    the one there now (``unknown`` otherwise: a dataset made outside ``tmskills reproduce`` and
    not adopted says nothing of the code that labelled it).
    """
    root = Path(root)
    stamp: dict = {}
    dataset = None
    if data is not None and (root / data / "manifest.json").is_file():
        from tmskills.data import manifest_of

        stamp["dataset_config"] = manifest_of(root / data).get("config_hash", docs_blocks.UNKNOWN)
        dataset = docs_blocks.dataset_digest(root / data)
        stamp["dataset"] = dataset
    if model is not None:
        from tmskills.learn.checkpoint import load_checkpoint, model_file, weights_digest

        ckpt = load_checkpoint(model_file(root / model))
        stamp["model"] = weights_digest(ckpt["state_dict"])[: docs_blocks.DIGITS]
        trained_on = (ckpt.get("manifest_hash") or docs_blocks.UNKNOWN)[: docs_blocks.DIGITS]
        if trained_on != dataset:  # the model was not trained on `data`: name what it was trained on
            stamp["dataset_config"], stamp["dataset"] = docs_blocks.UNKNOWN, trained_on
            dataset = trained_on
    stamp["commit"] = docs_blocks.commit(root)
    stamp["labels"] = _labels_of(root, dataset)
    return stamp


def _labels_of(root: Path, dataset: str | None) -> str:
    try:
        collect = json.loads((root / STAMPS / "collect.json").read_bytes())
    except (OSError, ValueError):
        return docs_blocks.UNKNOWN
    made = (collect.get("outputs") or {}).get(DATA)
    if dataset is not None and made != dataset:
        return docs_blocks.UNKNOWN
    return collect.get("label_sources", docs_blocks.UNKNOWN)


def _write(root: Path, page: str, blocks: dict[str, str], stamp: dict) -> dict:
    moved = {}
    for name, content in blocks.items():
        old = docs_blocks.write_block(Path(root) / page, name, content, stamp)
        moved[f"{page}#{name}"] = docs_blocks.moved_figures(old, content)
    return moved


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_bytes())
    except FileNotFoundError:
        raise UserError(f"{path} does not exist (the stage that writes it has not run)") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from None


# --------------------------------------------------------------------------- figures


def _mean(stat, digits=2) -> str:
    if not stat or stat.get("mean") is None:
        return NONE
    return f"{stat['mean']:.{digits}f}"


def _pm(stat, digits=2) -> str:
    if not stat or stat.get("mean") is None:
        return NONE
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def _g(value) -> str:
    return NONE if value is None else f"{value:g}"


def _bold(text: str, bold: bool = True) -> str:
    return f"**{text}**" if bold and text != NONE else text


# --------------------------------------------------------------------------- results.md, README

TABLE1_ROWS = (  # (key in results["test"], label); rows whose run was not evaluated are left out
    ("model", "TCN, default recipe ({filters} filters)"),
    ("tcn_curved", "TCN, default recipe on the curved panel only (`data/paper`, 30 epochs)"),
    ("tcn_paper", "TCN, `--preset paper` (the paper's recipe and data)"),
    ("gru", "GRU (same inputs, decoder, recipe; hidden 64)"),
    ("lstm", "LSTM (same inputs, decoder, recipe; hidden 64)"),
)
TABLE2_ROWS = (
    ("model", "TCN, default recipe"),
    ("tcn_curved", "TCN, default recipe, curved panel only"),
    ("tcn_paper", "TCN, `--preset paper`"),
    ("gru", "GRU"),
    ("lstm", "LSTM"),
)
ZERO_SHOT = ("planar", "inclined", "planar_hfield", "inclined_hfield")


def table1(results: dict, filters: int) -> str:
    test, paper = results["test"], results.get("paper", {}).get("test", {})
    lines = [
        "| estimator | MAPE(P+3) % | MAPE(\\|P\\|≥0.05 W) % | MAPE_sum % | paper MAPE % | paper MAPE_sum % |",
        "|---|---|---|---|---|---|",
    ]
    for key, label in TABLE1_ROWS:
        m = test.get(key)
        if m is None:
            continue
        p = paper.get("model", {}) if key == "model" else {}
        lines.append(
            f"| {label.format(filters=filters)} | {_pm(m.get('mape'))} | {_pm(m.get('mape_active'))} | "
            f"{_bold(_pm(m.get('mape_sum')), key == 'model')} | {_g(p.get('mape'))} | {_g(p.get('mape_sum'))} |"
        )
    expert_paper = paper.get("expert", {}).get("mape_sum")
    lines.append(
        f"| expert `∫μ‖f_d‖‖ẋ_d‖dt` | {NONE} | {NONE} | {_pm(test['expert']['mape_sum'], 1)} | {NONE} | "
        f"{_g(expert_paper)} |"
    )
    return "\n".join(lines)


def table2(results: dict) -> str:
    lines = [
        "| surface | estimator | MAPE(P+3) % | MAPE(\\|P\\|≥0.05 W) % | MAPE_sum % | paper MAPE / MAPE_sum % |",
        "|---|---|---|---|---|---|",
    ]
    tuned = results.get("finetuned", {})
    for surface in ZERO_SHOT:
        entry = results.get(surface)
        if entry is None:
            continue
        box = "hfield" not in surface
        paper = results.get("paper", {}).get(surface, {}).get("model", {})
        first = True
        for key, label in TABLE2_ROWS:
            m = entry.get(key)
            if m is None:
                continue
            where = f"{surface} ({entry['n_skills']})" if first else surface
            ref = f"{paper['mape']:g} / {paper['mape_sum']:g}" if key == "model" and paper else NONE
            lines.append(
                f"| {where} | {label} | {_mean(m.get('mape'))} | {_mean(m.get('mape_active'))} | "
                f"{_bold(_pm(m.get('mape_sum')), box and key == 'model')} | {ref} |"
            )
            first = False
        t = tuned.get(surface)
        if t is not None:
            k, n = t.get("k"), t.get("n_skills")
            was = _mean(t.get("pretrained", {}).get("mape_sum"))
            lines.append(
                f"| {surface} | TCN, decoder fine-tuned on {k} skills (scored on the other {n}) | "
                f"{_mean(t['model'].get('mape'))} | {_mean(t['model'].get('mape_active'))} | "
                f"{_bold(_pm(t['model'].get('mape_sum')), box)} (was {was}) | {NONE} |"
            )
            if t.get("scaled") is not None:
                lines.append(
                    f"| {surface} | TCN × {t['scale']:.3f}, one scale fitted on the same {k} skills' energies | "
                    f"{NONE} | {NONE} | {_pm(t['scaled'].get('mape_sum'))} | {NONE} |"
                )
        lines.append(f"| {surface} | expert | {NONE} | {NONE} | {_pm(entry['expert']['mape_sum'], 1)} | {NONE} |")
    return "\n".join(lines)


def friction_table(results: dict) -> str:
    rows = results.get("friction") or {}
    with_mu = any("friction_model" in e for e in rows.values())
    head = "| μ | skills | TCN trained at μ = 0.4 (the paper's inputs) |"
    head += " TCN with μ as an input (`--friction-input`, `runs/tcn_mu`) |" if with_mu else ""
    lines = [head + " expert |", "|---|---|---|" + ("---|" if with_mu else "") + "---|"]
    for mu, e in rows.items():
        cells = [mu, str(e["n_skills"]), _pm(e["model"].get("mape_sum"))]
        if with_mu:
            cells.append(_pm((e.get("friction_model") or {}).get("mape_sum")))
        cells.append(_mean(e["expert"]["mape_sum"], 1))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


ABLATION_ROWS = (  # (key, recipe, data); rows whose run was not evaluated are left out
    (
        "tcn_paper_half",
        "`--preset paper` (Adam 1e-4, 20 epochs, patience 5, 64 filters)",
        "half the training skills (`--train-fraction 0.5`)",
    ),
    ("tcn_paper", "`--preset paper`", "+ twice the skills (all of the curved panel's)"),
    ("tcn_f64", "+ cosine from 2e-3 over 30 epochs, 64 filters (`runs/tcn_f64`)", "the curved panel's"),
    ("tcn_curved", "+ 48 filters (`runs/tcn_curved`)", "the curved panel's"),
    ("model", "17 epochs (**the default**)", "+ 100 procedural surfaces (the default dataset)"),
)
# A row's recipe says what it adds to the row above; where that row's run is missing, all of it.
ABLATION_PREDECESSOR = {row[0]: above[0] for above, row in zip(ABLATION_ROWS, ABLATION_ROWS[1:])}
ABLATION_WITHOUT_PREDECESSOR = {
    "tcn_curved": "+ cosine from 2e-3 over 30 epochs, 48 filters (`runs/tcn_curved`)",
    "model": "+ cosine from 2e-3 over 17 epochs, 48 filters (**the default**)",
}


def ablation_table(results: dict) -> str:
    lines = [
        "| recipe | data | test | test MAPE_sum | planar | inclined | planar_hfield | inclined_hfield |",
        "|---|---|---|---|---|---|---|---|",
    ]
    present = [r for r in ABLATION_ROWS if r[0] in results["test"]]
    for key, recipe, data in present:
        if key in ABLATION_WITHOUT_PREDECESSOR and ABLATION_PREDECESSOR[key] not in results["test"]:
            recipe = ABLATION_WITHOUT_PREDECESSOR[key]
        bold = key == "model"
        test = results["test"][key]
        zs = [_bold(_mean((results.get(s) or {}).get(key, {}).get("mape_sum")), bold) for s in ZERO_SHOT]
        lines.append(
            f"| {recipe} | {data} | {_bold(_mean(test.get('mape_active')), bold)} | "
            f"{_bold(_pm(test.get('mape_sum')), bold)} | " + " | ".join(zs) + " |"
        )
    tuned = results.get("finetuned", {})
    if tuned:
        k = next(iter(tuned.values())).get("k")
        zs = [_mean((tuned.get(s) or {}).get("model", {}).get("mape_sum")) for s in ZERO_SHOT]
        lines.append(
            f"| default, + decoder fine-tuned on {k} skills of the new surface | all + {k} | {NONE} | {NONE} | "
            + " | ".join(zs)
            + " |"
        )
    return "\n".join(lines)


def _filters(root: Path, model: str) -> int:
    from tmskills.learn.checkpoint import load_checkpoint, model_file

    return int(load_checkpoint(model_file(Path(root) / model))["model_config"]["filters"])


def publish_results(root: Path) -> dict:
    """Tables 1 and 2, friction transfer and the ablation (docs/results.md), Table 1 in the README."""
    root = Path(root)
    results = _read_json(root / MODEL / "results.json")
    if "test" not in results:
        raise UserError(f"{root / MODEL / 'results.json'} has no test set: not the default dataset's evaluation")
    stamp = provenance(root)
    t1 = table1(results, _filters(root, MODEL))
    moved = _write(
        root,
        "docs/results.md",
        {
            "results-table1": t1,
            "results-table2": table2(results),
            "results-friction": friction_table(results),
            "results-ablation": ablation_table(results),
        },
        stamp,
    )
    moved.update(_write(root, "README.md", {"readme-table1": t1}, stamp))
    return moved


HELDOUT = "runs/tcn/eval_heldout/results.json"  # the evaluate-heldout stage's
# (label, [(results file, set), ...], target): the sets a row pairs up, "main" = runs/tcn/results.json
TRANSFER_ROWS = (
    ("held-out family `ridges`", [("heldout", "ridges-zeroshot")], "≤ 3 (≤ 8)"),
    (
        "held-out seeds of `waves` / `bumps`",
        [("heldout", "waves-zeroshot"), ("heldout", "bumps-zeroshot")],
        "≤ 3 (≤ 8)",
    ),
    ("held-out boxes, planar / inclined", [("heldout", "planar"), ("heldout", "inclined")], "≤ 3 (≤ 8)"),
    ("zero-shot boxes, planar / inclined, Table 2's", [("main", "planar"), ("main", "inclined")], NONE),
    ("zero-shot height-field boxes", [("main", "planar_hfield"), ("main", "inclined_hfield")], NONE),
    ("curved test split, Table 1's", [("main", "test")], "≤ 1.06"),
    ("test surfaces of the trained families `waves` / `bumps`", [("main", "waves-test"), ("main", "bumps-test")], NONE),
)
TRANSFER_MODELS = (("model", "default model"), ("tcn_curved", "curved panel only (`runs/tcn_curved`)"))


def transfer_table(main: dict, heldout: dict) -> str:
    """Held-out and seen surfaces side by side for the default and the curved-only model:
    MAPE_sum % (working-step MAPE %), means over skills."""
    files = {"main": main, "heldout": heldout}
    models = [(k, label) for k, label in TRANSFER_MODELS if k in (main.get("test") or {})]
    lines = [
        "| set (skills) | " + " | ".join(label for _, label in models) + " | target |",
        "|---|" + "---|" * len(models) + "---|",
    ]
    for label, sets, target in TRANSFER_ROWS:
        found = [files[f].get(name) for f, name in sets]
        entries: list[dict] = [e for e in found if e is not None]
        if len(entries) < len(found):
            continue
        cells = []
        for key, _ in models:
            stats = [e.get(key) or {} for e in entries]
            total = " / ".join(_mean(m.get("mape_sum")) for m in stats)
            active = " / ".join(_mean(m.get("mape_active")) for m in stats)
            cells.append(f"{total} ({active})")
        counts = " / ".join(str(e["n_skills"]) for e in entries)
        lines.append(f"| {label} ({counts}) | " + " | ".join(cells) + f" | {target} |")
    return "\n".join(lines)


def publish_transfer(root: Path) -> dict:
    """docs/results.md's transfer table, from the evaluations on data/default and data/heldout_surfaces."""
    root = Path(root)
    main, heldout = _read_json(root / MODEL / "results.json"), _read_json(root / HELDOUT)
    if not any(k.endswith("-zeroshot") for k in heldout):
        raise UserError(f"{root / HELDOUT} holds no held-out surface: not data/heldout_surfaces' evaluation")
    return _write(root, "docs/results.md", {"results-transfer": transfer_table(main, heldout)}, provenance(root))


# --------------------------------------------------------------------------- area.md


def _area_script(root: Path):
    path = Path(root) / "scripts" / "area_scenarios.py"
    spec = importlib.util.spec_from_file_location("_area_scenarios", path)
    if spec is None or spec.loader is None:
        raise UserError(f"{path}: cannot be loaded as a Python module")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def publish_area(root: Path) -> dict:
    """docs/area.md's scenario table (seen defects, unseen defects, ordinary panels), as the script prints it."""
    root = Path(root)
    result = _read_json(root / "runs" / "area" / "area_scenarios.json")
    rows = result.get("rows") or []
    if not rows:
        raise UserError(f"{root / 'runs/area/area_scenarios.json'} holds no rows (the scenarios did not run)")
    return _write(root, "docs/area.md", {"area-scenarios": _area_script(root).markdown(rows)}, provenance(root))


# --------------------------------------------------------------------------- benchmarks.md

BENCH = "runs/bench/control_loop.json"


def bench_table(result: dict) -> str:
    rows = result.get("surfaces") or [result]
    lines = [
        "| surface | raw `mj_step`/s (Python loop, a held state) | UFIC + tank + physics, compiled/s "
        "| through `WipingEnv.step`/s | ratio env/raw (target ≥ 0.5) | raw `mj_step`/s on the env's own states "
        "| ratio env/own raw (target ≥ 0.85) | `mujoco.rollout` / own raw | × real time (target ≥ 50) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        own = (
            f"{r['own_raw_steps_per_s']:,.0f} | {r['own_ratio']:.2f} | {r['own_rollout_ratio']:.2f}"
            if "own_ratio" in r
            else "– | – | –"
        )
        lines.append(
            f"| {r['surface']} | {r['raw_steps_per_s']:,.0f} | {r['loop_steps_per_s']:,.0f} | "
            f"{r['env_steps_per_s']:,.0f} | {r['ratio']:.2f} | {own} | {r['realtime_factor']:.1f} |"
        )
    return "\n".join(lines)


def publish_bench(root: Path) -> dict:
    """The control-loop speed table of docs/benchmarks.md (no dataset or model: code and machine only)."""
    root = Path(root)
    text = (root / BENCH).read_text() if (root / BENCH).is_file() else ""
    lines = [line for line in text.splitlines() if line.startswith("{")]
    if not lines:
        raise UserError(f"{root / BENCH}: no JSON line (the benchmark did not finish)")
    result = json.loads(lines[-1])
    stamp = {"commit": docs_blocks.commit(root), "labels": docs_blocks.label_sources_hash(root)}
    return _write(root, "docs/benchmarks.md", {"bench-control-loop": bench_table(result)}, stamp)


# --------------------------------------------------------------------------- safety.md

SAFETY = "runs/tcn/safety/results.json"
SCENARIO_LABELS = {
    "dropoff_5cm": "edge, board 5 cm",
    "dropoff_12cm": "edge, board 12 cm",
    "dropoff_30cm": "edge, board 30 cm",
    "dropoff_12cm_long": "edge, 12 cm, long line",
    "dropoff_30cm_long": "edge, 30 cm, long line",
    "hole": "hole (16 × 8 cm, 12 cm pocket)",
    "sinking": "surface lowered 3 cm in 0.1 s",
}
BUDGET_ORDER = ("low", "high", "expert", "learned", "learned_no_detector")
SCENARIO_BUDGETS = {
    "low": "low",
    "high": "high 200 J",
    "expert": "expert",
    "learned": "**learned (watch)**",
    "learned_no_detector": "learned, no watch",
}


def _num(row, key, digits=2, std=True, brackets_max=False) -> str:
    if not row or row.get(key) is None:
        return NONE
    text = f"{row[key]:.{digits}f}"
    if std and row.get(f"{key}_std") is not None:
        text += f" ± {row[f'{key}_std']:.{digits}f}"
    if brackets_max and row.get(f"{key}_max") is not None:
        text += f" [{row[f'{key}_max']:.{digits}f}]"
    return text


def _held(mj, digits=1) -> str:
    return NONE if mj is None else (f"{mj:,.0f}" if mj >= 100 else f"{mj:.{digits}f}")


def _budgets(table: dict) -> list[str]:
    return [b for b in BUDGET_ORDER if b in table] + [b for b in table if b not in BUDGET_ORDER]


def safety_tracking_table(result: dict) -> str:
    tracking = result["tracking"]
    labels = {
        "low": "low 0.03 J",
        "high": "high 200 J",
        "learned": "learned (watch, margin auto)",
        "learned_no_detector": "learned, no watch",
    }
    if "expert" in tracking and tracking["expert"].get("energy_drawn_j") is not None:
        labels["expert"] = f"expert (≈ {tracking['expert']['energy_drawn_j']:.2f} J)"
    lines = [
        "| budget | force RMSE (N) | contact ratio | completed | energy drawn (J) | held in tank (mJ) | halted |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in _budgets(tracking):
        row = tracking[name]
        halted = round((row.get("halted_rate") or 0.0) * row.get("seeds", 0))
        lines.append(
            f"| {labels.get(name, name)} | {_num(row, 'force_rmse')} | {_num(row, 'contact_ratio', std=False)} | "
            f"{_num(row, 'completed', std=False)} | {_num(row, 'energy_drawn_j', std=False)} | "
            f"{_held(row.get('held_mj'))} | {halted} |"
        )
    return "\n".join(lines)


def _hit(row) -> str:
    rate = row.get("hit_rate") or 0.0
    return "no" if rate == 0 else "yes" if rate == 1 else f"{rate:.2f} of seeds"


def safety_contact_loss_table(result: dict) -> str:
    loss, paper = result["contact_loss"], result.get("paper", {}).get("contact_loss", {})
    lines = [
        "| budget | fall (cm) | beyond pressing (cm) | peak force on the board (N) | hit | halted after loss (ms) "
        "| paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in _budgets(loss):
        row, p = loss[name], paper.get(name)
        ref = NONE
        if p is not None:
            force = "" if p.get("peak_force_n") is None else f"{p['peak_force_n']:.2f} N, "
            ref = f"{p['fall_cm']:.2f} cm, {force}{'hit' if p.get('hit') else 'no hit'}"
        peak = "0" if not row.get("peak_force_n") else _num(row, "peak_force_n")
        bold = name == "learned"
        cells = [_num(row, "fall_cm"), _num(row, "fall_beyond_cm"), peak, _hit(row)]
        lines.append(
            f"| {SCENARIO_BUDGETS.get(name, name).strip('*')} | "
            + " | ".join(_bold(c, bold) for c in cells)
            + f" | {_num(row, 'halt_after_loss_ms', 1)} | {ref} |"
        )
    return "\n".join(lines)


def safety_scenarios_table(result: dict) -> str:
    scenarios = result["scenarios"]
    budgets = _budgets(next(iter(scenarios.values())))
    head = "| {} | " + " | ".join(SCENARIO_BUDGETS.get(b, b) for b in budgets) + " |"
    rule = "|---" * (len(budgets) + 1) + "|"
    fall = [head.format("scenario"), rule]
    force = [head.format("peak force (N) / hit rate"), rule]
    for name, rows in scenarios.items():
        label = SCENARIO_LABELS.get(name, name)
        cells = [_bold(_num(rows[b], "fall_beyond_cm", brackets_max=True), b == "learned") for b in budgets]
        fall.append(f"| {label} | " + " | ".join(cells) + " |")
        peaks = []
        for b in budgets:
            peak = rows[b].get("peak_force_n") or 0.0
            text = f"{'0' if peak == 0 else f'{peak:.1f}'} / {rows[b].get('hit_rate') or 0:g}"
            peaks.append(_bold(text, b == "learned"))
        force.append(f"| {label.split(' (')[0]} | " + " | ".join(peaks) + " |")
    return "\n".join(fall) + "\n\n" + "\n".join(force)


def safety_ordinary_table(result: dict) -> str:
    ordinary = result["ordinary"]
    high = (ordinary.get("high") or {}).get("held_mj")
    lines = [
        "| budget | stopped by the watch | completed (min) | force RMSE (N) | held in tank, mean (mJ) |",
        "|---|---|---|---|---|",
    ]
    for name in _budgets(ordinary):
        row = ordinary[name]
        watched = name == "learned"
        stops = f"{row.get('false_stops', 0)} / {row.get('seeds')}" if watched else NONE
        done = f"{_num(row, 'completed', std=False)} ({row.get('completed_min', float('nan')):.3f})"
        rmse = _num(row, "force_rmse")
        held = _held(row.get("held_mj"), 2)
        if watched and row.get("force_rmse_vs_high") is not None:
            rmse += f" ({row['force_rmse_vs_high']:.3f} × high)"
        cells = [stops, done, rmse, held]
        if watched:
            cells = [_bold(c) for c in cells]
            if high and row.get("held_mj"):
                cells[3] += f" ({high / row['held_mj']:,.0f}× less than the 200 J tank)"
        lines.append(f"| {SCENARIO_BUDGETS.get(name, name)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fall_pair(rows: dict, names) -> str:
    return " / ".join(
        f"{rows[n]['fall_beyond_cm']:.2f} [{rows[n]['fall_beyond_cm_max']:.2f}]" if n in rows else NONE for n in names
    )


def _halt_pair(rows: dict, names) -> str:
    out = []
    for n in names:
        r = rows.get(n) or {}
        ms = r.get("halt_after_loss_ms")
        out.append(NONE if ms is None else f"{ms:.1f} [{r.get('halt_after_loss_ms_max', ms):.0f}]")
    return " / ".join(out)


def safety_robustness_table(result: dict) -> str:
    watch = result["watch"]
    names = [n for n in ("dropoff_12cm_long", "sinking") if n in result.get("scenarios", {})]
    lines = [
        "| F/T noise (N, 1 kHz) | false stops, ordinary wipes | lowest filtered f_n / f_d | fall beyond pressing (cm) "
        "| halted after loss (ms), mean [max] |",
        "|---|---|---|---|---|",
    ]
    learned = (result.get("ordinary") or {}).get("learned", {})
    base = {n: result["scenarios"][n]["learned"] for n in names}
    low = learned.get("min_force_ratio_min")
    lines.append(
        f"| 0 | {learned.get('false_stops', NONE)} | {NONE if low is None else f'{low:.2f}'} | "
        f"{_fall_pair(base, names)} | {_halt_pair(base, names)} |"
    )
    for sigma, row in watch.get("noise", {}).items():
        o = row.get("ordinary", {})
        low = o.get("min_force_ratio_min")
        lines.append(
            f"| {float(sigma):g} | {o.get('false_stops', NONE)} | {NONE if low is None else f'{low:.2f}'} | "
            f"{_fall_pair(row, names)} | {_halt_pair(row, names)} |"
        )
    lines += ["", "| latency (ms) | learned schedule + watch | 200 J tank + watch |", "|---|---|---|"]
    for ms, row in watch.get("latency", {}).items():
        learned_rows = {n: r["learned"] for n, r in row.items()}
        high_rows = {n: r["high_with_watch"] for n, r in row.items()}
        lines.append(f"| {ms} | {_fall_pair(learned_rows, names)} | {_fall_pair(high_rows, names)} |")
    return "\n".join(lines)


def publish_safety(root: Path) -> dict:
    """docs/safety.md's tables: tracking, contact loss, the scenarios, ordinary wipes, robustness."""
    root = Path(root)
    result = _read_json(root / SAFETY)
    blocks = {"safety-tracking": safety_tracking_table(result)}
    if result.get("contact_loss"):
        blocks["safety-contact-loss"] = safety_contact_loss_table(result)
    if result.get("scenarios"):
        blocks["safety-scenarios"] = safety_scenarios_table(result)
    if result.get("ordinary"):
        blocks["safety-ordinary"] = safety_ordinary_table(result)
    if result.get("watch") and result.get("scenarios"):
        blocks["safety-robustness"] = safety_robustness_table(result)
    return _write(root, "docs/safety.md", blocks, provenance(root))


# --------------------------------------------------------------------------- pictures

PICTURES = {  # docs/img/NAME: the run's picture it is a copy of
    "docs/img/power_curved.png": "runs/tcn/eval/power_curved.png",
    "docs/img/power_planar.png": "runs/tcn/eval/power_planar.png",
    "docs/img/contact_loss_fall.png": "runs/tcn/safety/contact_loss_fall.png",
    "docs/img/fall_dropoff_30cm_long.png": "runs/tcn/safety/fall_dropoff_30cm_long.png",
    "docs/img/fall_hole.png": "runs/tcn/safety/fall_hole.png",
    "docs/img/coverage.png": "runs/tcn/safety/coverage.png",
    "docs/img/area_planar_hole.png": "runs/area/planar_hole.png",
    "docs/img/area_curved_pocket.png": "runs/area/curved_pocket.png",
    "docs/img/area_planar_hole_seen.png": "runs/area/planar_hole_seen.png",
    "docs/img/area_curved_pocket_seen.png": "runs/area/curved_pocket_seen.png",
    "docs/img/heatmap_curved.png": "runs/heatmap/heatmap_curved.png",
}


def publish_pictures(root: Path) -> dict:
    """Copy the pictures the docs show from the runs that drew them (evaluate, safety, area)."""
    import shutil

    from tmskills.io import atomic_write

    root = Path(root)
    absent = [src for src in PICTURES.values() if not (root / src).is_file()]
    if absent:
        raise UserError(f"{', '.join(absent)} not drawn (the stage that draws it did not run with its pictures)")
    for dst, src in PICTURES.items():

        def copy(tmp: Path, src: str = src) -> None:
            shutil.copyfile(root / src, tmp)

        atomic_write(root / dst, copy)
    return {}
