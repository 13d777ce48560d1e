"""tmskills.reproduce_tables: the docs' tables written from result files, in the pages' own formats.

Results dictionaries shaped as `tmskills evaluate` writes them (runs/tcn/results.json), with the
figures the docs printed: the generated tables read as the hand-written ones did, a friction-input
model and the 64-filter run add their column and row, and publishing writes stamped blocks and
names the figures that moved.
"""

from __future__ import annotations

import json
from pathlib import Path

from tmskills import docs_blocks, reproduce_tables

ROOT = Path(__file__).resolve().parents[1]


def _s(mean, std=0.0):
    return {"mean": mean, "std": std}


def _m(mape, active, total, std=0.0):
    return {"mape": _s(mape, 0.28), "mape_active": _s(active, 1.90), "mape_sum": _s(total, std)}


def _results():
    test = {
        "model": _m(0.47, 4.98, 1.06, 0.96),
        "expert": {"mape_sum": _s(75.5, 8.2)},
        "n_skills": 177,
        "tcn_paper": _m(0.64, 6.48, 1.61, 1.51),
        "tcn_paper_half": _m(0.9, 7.95, 2.47, 2.20),
        "lstm": _m(0.40, 4.18, 0.95, 0.96),
    }
    planar = {"model": _m(0.71, 8.07, 4.04, 2.68), "expert": {"mape_sum": _s(69.5, 7.8)}, "n_skills": 120}
    planar["tcn_paper"] = _m(0.82, 9.66, 4.72, 3.65)
    planar["tcn_paper_half"] = _m(0.9, 9.9, 6.22)
    tuned = {
        "model": _m(0.66, 7.42, 2.56, 2.02),
        "pretrained": _m(0.7, 8.0, 4.01),
        "scale": 0.9643,
        "scaled": {"mape_sum": _s(2.54, 1.91)},
        "expert": {"mape_sum": _s(69.0)},
        "n_skills": 110,
        "k": 10,
        "skills": [],
    }
    friction = {"0.3": {"model": {"mape_sum": _s(5.66, 2.65)}, "expert": {"mape_sum": _s(79.9)}, "n_skills": 85}}
    return {
        "paper": {
            "test": {"model": {"mape": 7.93, "mape_sum": 2.28}, "expert": {"mape_sum": 116.0}},
            "planar": {"model": {"mape": 14.98, "mape_sum": 11.57}},
        },
        "model_kind": "tcn",
        "test": test,
        "planar": planar,
        "friction": friction,
        "finetuned": {"planar": tuned},
    }


def test_table1_reads_as_the_docs_printed_it():
    assert reproduce_tables.table1(_results(), 48).splitlines() == [
        "| estimator | MAPE(P+3) % | MAPE(\\|P\\|≥0.05 W) % | MAPE_sum % | paper MAPE % | paper MAPE_sum % |",
        "|---|---|---|---|---|---|",
        "| TCN, default recipe (48 filters) | 0.47 ± 0.28 | 4.98 ± 1.90 | **1.06 ± 0.96** | 7.93 | 2.28 |",
        "| TCN, `--preset paper` (the paper's recipe and data) | 0.64 ± 0.28 | 6.48 ± 1.90 | 1.61 ± 1.51 | – | – |",
        "| LSTM (same inputs, decoder, recipe; hidden 64) | 0.40 ± 0.28 | 4.18 ± 1.90 | 0.95 ± 0.96 | – | – |",
        "| expert `∫μ‖f_d‖‖ẋ_d‖dt` | – | – | 75.5 ± 8.2 | – | 116 |",
    ]


def test_table2_has_the_fine_tuned_and_scaled_rows_and_bolds_the_boxes_default():
    lines = reproduce_tables.table2(_results()).splitlines()
    assert lines[2] == "| planar (120) | TCN, default recipe | 0.71 | 8.07 | **4.04 ± 2.68** | 14.98 / 11.57 |"
    assert lines[3] == "| planar | TCN, `--preset paper` | 0.82 | 9.66 | 4.72 ± 3.65 | – |"
    assert lines[4] == (
        "| planar | TCN, decoder fine-tuned on 10 skills (scored on the other 110) | 0.66 | 7.42 | "
        "**2.56 ± 2.02** (was 4.01) | – |"
    )
    assert lines[5] == (
        "| planar | TCN × 0.964, one scale fitted on the same 10 skills' energies | – | – | 2.54 ± 1.91 | – |"
    )
    assert lines[6] == "| planar | expert | – | – | 69.5 ± 7.8 | – |" and len(lines) == 7


def test_the_friction_table_gains_the_friction_input_models_column_when_it_was_evaluated():
    results = _results()
    assert reproduce_tables.friction_table(results).splitlines()[2] == "| 0.3 | 85 | 5.66 ± 2.65 | 79.9 |"
    results["friction"]["0.3"]["friction_model"] = {"mape_sum": _s(1.4, 0.9)}
    lines = reproduce_tables.friction_table(results).splitlines()
    assert "`--friction-input`" in lines[0] and lines[2] == "| 0.3 | 85 | 5.66 ± 2.65 | 1.40 ± 0.90 | 79.9 |"


def test_the_ablation_adds_one_change_per_row_and_spells_out_a_row_whose_predecessor_is_missing():
    results = _results()
    lines = reproduce_tables.ablation_table(results).splitlines()
    assert [line.split(" | ")[0] for line in lines[2:]] == [
        "| `--preset paper` (Adam 1e-4, 20 epochs, patience 5, 64 filters)",
        "| `--preset paper`",
        "| + cosine from 2e-3 over 17 epochs, 48 filters (**the default**)",
        "| default, + decoder fine-tuned on 10 skills of the new surface",
    ]
    results["test"]["tcn_curved"] = _m(0.45, 4.9, 1.05, 0.9)
    lines = reproduce_tables.ablation_table(results).splitlines()
    assert lines[4].startswith(
        "| + cosine from 2e-3 over 30 epochs, 48 filters (`runs/tcn_curved`) | the curved panel's |"
    )
    assert lines[5].startswith(
        "| 17 epochs (**the default**) | + 100 procedural surfaces (the default dataset) | **4.98** |"
    )
    results["test"]["tcn_f64"] = _m(0.5, 5.3, 1.20, 1.0)
    lines = reproduce_tables.ablation_table(results).splitlines()
    assert lines[4].startswith(
        "| + cosine from 2e-3 over 30 epochs, 64 filters (`runs/tcn_f64`) | the curved panel's | 5.30 | 1.20 ± 1.00 |"
    )
    assert lines[5].startswith("| + 48 filters (`runs/tcn_curved`) | the curved panel's | 4.90 | 1.05 ± 0.90 |")
    assert lines[6].startswith("| 17 epochs (**the default**) |")


def test_publishing_writes_stamped_blocks_and_names_the_figures_that_moved(tmp_path, monkeypatch):
    stamp = {"dataset_config": "c" * 16, "dataset": "d" * 16, "model": "m" * 16, "commit": "abc", "labels": "l" * 16}
    monkeypatch.setattr(reproduce_tables, "provenance", lambda root: stamp)
    monkeypatch.setattr(reproduce_tables, "_filters", lambda root, model: 48)
    (tmp_path / "runs" / "tcn").mkdir(parents=True)
    (tmp_path / "runs" / "tcn" / "results.json").write_text(json.dumps(_results()))
    (tmp_path / "docs").mkdir()
    names = ("results-table1", "results-table2", "results-friction", "results-ablation")
    (tmp_path / "docs" / "results.md").write_text(
        "".join(f"<!-- gen:{n}:begin -->\n<!-- gen:{n}:end -->\n" for n in names)
    )
    old_table1 = reproduce_tables.table1(_results(), 48).replace("1.06 ± 0.96", "1.00 ± 0.96")
    (tmp_path / "README.md").write_text(
        f"<!-- gen:readme-table1:begin -->\n{old_table1}\n<!-- gen:readme-table1:end -->\n"
    )
    moved = reproduce_tables.publish_results(tmp_path)
    assert moved["README.md#readme-table1"] == ["TCN, default recipe (48 filters): MAPE_sum % 1.00 → 1.06"]
    assert moved["docs/results.md#results-table1"] == []  # a block written for the first time moved nothing
    blocks = docs_blocks.read_blocks(tmp_path / "docs" / "results.md") + docs_blocks.read_blocks(tmp_path / "README.md")
    assert [b.name for b in blocks] == [*names, "readme-table1"]
    assert docs_blocks.check_blocks(blocks, labels="l" * 16) == []
    assert all(b.stamp["model"] == "m" * 16 for b in blocks)


def test_the_control_loop_table_reads_as_the_benchmark_page_printed_it():
    row = {
        "surface": "planar",
        "raw_steps_per_s": 79147.2,
        "loop_steps_per_s": 88271.0,
        "env_steps_per_s": 54880.4,
        "ratio": 0.6934,
        "realtime_factor": 54.88,
    }
    assert reproduce_tables.bench_table({"surfaces": [row]}).splitlines()[2] == (
        "| planar | 79,147 | 88,271 | 54,880 | 0.69 | – | – | – | 54.9 |"  # a result from before the own states
    )
    row.update(own_raw_steps_per_s=61234.5, own_ratio=0.8962, own_rollout_ratio=1.0449)
    assert reproduce_tables.bench_table({"surfaces": [row]}).splitlines()[2] == (
        "| planar | 79,147 | 88,271 | 54,880 | 0.69 | 61,234 | 0.90 | 1.04 | 54.9 |"
    )


def _agg(**values):
    """A budget's summary as tmskills.morph.experiments.aggregate writes it (mean, _std, _max)."""
    out = {"seeds": 3}
    for key, value in values.items():
        if isinstance(value, bool):
            out[key], out[f"{key}_rate"] = value, float(value)
        else:
            out[key], out[f"{key}_std"], out[f"{key}_max"] = value, 0.0, value
    return out


def _safety():
    loss = {
        "high": _agg(fall_cm=13.34, fall_beyond_cm=13.07, peak_force_n=30.51, hit=True, halt_after_loss_ms=None),
        "learned": _agg(fall_cm=0.33, fall_beyond_cm=0.07, peak_force_n=0.0, hit=False, halt_after_loss_ms=6.7),
    }
    falls = {"learned": {"fall_beyond_cm": 0.14, "fall_beyond_cm_max": 0.15, "halt_after_loss_ms": 6.7}}
    return {
        "tracking": {
            "low": _agg(
                force_rmse=4.73, contact_ratio=1.0, completed=0.17, energy_drawn_j=0.03, held_mj=3.3, halted=False
            ),
            "high": _agg(force_rmse=0.15, contact_ratio=1.0, completed=1.0, energy_drawn_j=1.99, held_mj=199120.0),
        },
        "contact_loss": loss,
        "scenarios": {"dropoff_12cm": loss, "sinking": loss},
        "ordinary": {
            "high": {**_agg(force_rmse=0.21, completed=1.0, held_mj=198737.0), "completed_min": 1.0, "false_stops": 0},
            "learned": {
                **_agg(force_rmse=0.20, completed=1.0, held_mj=1.29),
                "completed_min": 0.998,
                "false_stops": 0,
                "force_rmse_vs_high": 0.992,
                "min_force_ratio_min": 0.74,
            },
        },
        "watch": {
            "noise": {
                "0.5": {"ordinary": {"false_stops": 0, "min_force_ratio_min": 0.67}, "sinking": falls["learned"]}
            },
            "latency": {"10": {"sinking": {"learned": falls["learned"], "high_with_watch": falls["learned"]}}},
        },
        "paper": {"contact_loss": {"learned": {"fall_cm": 9.78, "peak_force_n": None, "hit": False}}},
    }


def test_the_safety_tables_carry_each_budgets_figures():
    result = _safety()
    tracking = reproduce_tables.safety_tracking_table(result).splitlines()
    assert tracking[2] == "| low 0.03 J | 4.73 ± 0.00 | 1.00 | 0.17 | 0.03 | 3.3 | 0 |"
    assert tracking[3] == "| high 200 J | 0.15 ± 0.00 | 1.00 | 1.00 | 1.99 | 199,120 | 0 |"
    loss = reproduce_tables.safety_contact_loss_table(result).splitlines()
    assert loss[2] == "| high 200 J | 13.34 ± 0.00 | 13.07 ± 0.00 | 30.51 ± 0.00 | yes | – | – |"
    assert loss[3] == (
        "| learned (watch) | **0.33 ± 0.00** | **0.07 ± 0.00** | **0** | **no** | 6.7 ± 0.0 | 9.78 cm, no hit |"
    )
    scenarios = reproduce_tables.safety_scenarios_table(result).split("\n\n")
    assert scenarios[0].splitlines()[2] == "| edge, board 12 cm | 13.07 ± 0.00 [13.07] | **0.07 ± 0.00 [0.07]** |"
    assert scenarios[1].splitlines()[3] == "| surface lowered 3 cm in 0.1 s | 30.5 / 1 | **0 / 0** |"
    ordinary = reproduce_tables.safety_ordinary_table(result).splitlines()
    assert ordinary[3] == (
        "| **learned (watch)** | **0 / 3** | **1.00 (0.998)** | **0.20 ± 0.00 (0.992 × high)** | "
        "**1.29** (154,060× less than the 200 J tank) |"
    )
    robustness = reproduce_tables.safety_robustness_table(result).splitlines()
    assert robustness[2] == "| 0 | 0 | 0.74 | 0.07 [0.07] | 6.7 [7] |"
    assert robustness[3] == "| 0.5 | 0 | 0.67 | 0.14 [0.15] | 6.7 [7] |"
    assert robustness[-1] == "| 10 | 0.14 [0.15] | 0.14 [0.15] |"


def test_the_transfer_table_pairs_held_out_and_seen_sets_for_both_models_and_drops_absent_rows():
    main = _results()
    main["test"]["tcn_curved"] = _m(0.47, 4.98, 1.06)
    main["planar"]["tcn_curved"] = _m(0.7, 8.07, 4.04)
    main["inclined"] = {"model": _m(0.7, 6.36, 2.03), "tcn_curved": _m(0.8, 9.09, 4.81), "n_skills": 117}
    heldout = {
        "ridges-zeroshot": {"model": _m(0.5, 6.06, 1.88), "tcn_curved": _m(0.9, 9.0, 3.5), "n_skills": 160},
        "planar": {"model": _m(0.5, 6.12, 1.99), "tcn_curved": _m(0.9, 8.36, 3.68), "n_skills": 40},
    }
    lines = reproduce_tables.transfer_table(main, heldout).splitlines()
    assert lines[0] == "| set (skills) | default model | curved panel only (`runs/tcn_curved`) | target |"
    assert lines[2] == "| held-out family `ridges` (160) | 1.88 (6.06) | 3.50 (9.00) | ≤ 3 (≤ 8) |"
    # no held-out inclined box, no waves/bumps: those rows are left out, not printed empty
    assert lines[3] == (
        "| zero-shot boxes, planar / inclined, Table 2's (120 / 117) | 4.04 / 2.03 (8.07 / 6.36) "
        "| 4.04 / 4.81 (8.07 / 9.09) | – |"
    )
    assert lines[4] == "| curved test split, Table 1's (177) | 1.06 (4.98) | 1.06 (4.98) | ≤ 1.06 |"
    assert len(lines) == 5
    del main["test"]["tcn_curved"]
    assert "curved panel only" not in reproduce_tables.transfer_table(main, heldout).splitlines()[0]
