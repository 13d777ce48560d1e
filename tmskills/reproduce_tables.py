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
    ("tcn_paper", "TCN, `--preset paper`"),
    ("gru", "GRU (same inputs, decoder, recipe; hidden 64)"),
    ("lstm", "LSTM (same inputs, decoder, recipe; hidden 64)"),
)
TABLE2_ROWS = (
    ("model", "TCN, default recipe"),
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
    ("tcn_paper", "`--preset paper`", "+ twice the skills (all of the default dataset's)"),
    ("tcn_f64", "+ cosine from 2e-3 over 30 epochs, 64 filters (`runs/tcn_f64`)", "all"),
    ("model", "+ 48 filters (**the default**)", "all"),
)


def ablation_table(results: dict) -> str:
    lines = [
        "| recipe | data | test | test MAPE_sum | planar | inclined | planar_hfield | inclined_hfield |",
        "|---|---|---|---|---|---|---|---|",
    ]
    present = [r for r in ABLATION_ROWS if r[0] in results["test"]]
    for key, recipe, data in present:
        if key == "model" and not any(r[0] == "tcn_f64" for r in present):
            recipe = "+ cosine from 2e-3 over 30 epochs, 48 filters (**the default**)"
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


# --------------------------------------------------------------------------- area.md


def _area_script(root: Path):
    path = Path(root) / "scripts" / "area_scenarios.py"
    spec = importlib.util.spec_from_file_location("_area_scenarios", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SEEN = ", seen in the scan"


def area_seen_table(rows) -> str:
    lines = [
        "| scenario | coverage of reachable | of surface present | halts | misses | recoveries | hits | energy (J) "
        "| calibrated bound (J) | mJ/cm² | map's mJ/cm² | strokes: drawn / map | refused | robot time (s) |",
        "|" + "---|" * 14,
    ]
    for r in rows:
        lines.append(
            f"| {r['scenario'].split(':')[0]} | {100 * r['coverage_reachable']:.1f} % | "
            f"{100 * r['coverage_present']:.1f} % | {r['halts']} | {r['misses']} | {r['recoveries']} | "
            f"{r['hits']} | {r['energy_j']:.2f} | {r['bound_j']:.2f} | {r['mj_per_cm2']:.1f} | "
            f"{r['map_mj_per_cm2']:.1f} | {r['wipe_over_map']:.3f} | {r['refused']} | {r['sim_s']:.0f} |"
        )
    return "\n".join(lines)


def publish_area(root: Path) -> dict:
    """The scenario table and the seen-in-the-scan table of docs/area.md."""
    root = Path(root)
    result = _read_json(root / "runs" / "area" / "area_scenarios.json")
    rows = result.get("rows") or []
    seen = [r for r in rows if SEEN in r["scenario"]]
    unseen = [r for r in rows if SEEN not in r["scenario"]]
    blocks = {"area-scenarios": _area_script(root).markdown(unseen)}
    if seen:
        blocks["area-seen"] = area_seen_table(seen)
    return _write(root, "docs/area.md", blocks, provenance(root))


# --------------------------------------------------------------------------- benchmarks.md

BENCH = "runs/bench/control_loop.json"


def bench_table(result: dict) -> str:
    rows = result.get("surfaces") or [result]
    lines = [
        "| surface | raw `mj_step`/s (Python loop) | UFIC + tank + physics, compiled/s | through `WipingEnv.step`/s "
        "| ratio env/raw (target ≥ 0.5) | × real time (target ≥ 50) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['surface']} | {r['raw_steps_per_s']:,.0f} | {r['loop_steps_per_s']:,.0f} | "
            f"{r['env_steps_per_s']:,.0f} | {r['ratio']:.2f} | {r['realtime_factor']:.1f} |"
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
