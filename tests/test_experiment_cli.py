"""``geosuction experiment ...`` and ``geosuction export``, and the runners behind them, at tiny scale."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("open3d")

from geosuction.cli import cli
from geosuction.evaluate import experiments as ex
from geosuction.evaluate.experiments.clutter import clutter_plan

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "data" / "cartons_848x480.npz"


def _invoke(*args):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_experiment_grasp_prints_table_ii_and_writes_outputs(tmp_path):
    r = _invoke("experiment", "grasp", "--scale", "0.03", "--method", "sobel", "--method", "knn",
                "--out", str(tmp_path), "--no-progress")
    assert r.exit_code == 0, r.output
    assert "Table II" in r.stdout and "robot" in r.stdout and "30/30 (1.00) [.89, 1.00]" in r.stdout
    for line in ("1    sim:default", "all  sim:default"):
        assert line in r.stdout
    for suffix in (".csv", "_records.csv", ".json", ".txt", ".png"):
        assert (tmp_path / f"grasp_gt{suffix}").stat().st_size > 0
    data = json.loads((tmp_path / "grasp_gt.json").read_text())
    assert data["meta"]["poses_per_level"] == {"1": 1, "2": 1, "3": 1}
    assert len(data["records"]) == 3 * 2
    assert {r["method"] for r in data["records"]} == {"sobel", "knn"}
    assert (tmp_path / "grasp_gt.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = (tmp_path / "grasp_gt.csv").read_text().splitlines()[0]
    assert "sim_default_sobel_rate" in header and "robot_sobel_ci_low" in header


def test_experiment_consistency_json(tmp_path):
    r = _invoke("experiment", "consistency", "--scale", "0.02", "--frames", "3", "--method", "sobel",
                "--json", "--no-progress")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    rows = {(row["level"], row["method"]): row for row in data["rows"]}
    assert set(rows) == {(1, "sobel"), (2, "sobel"), (3, "sobel"), ("all", "sobel")}
    assert rows[("all", "sobel")]["n"] == 3 and rows[("all", "sobel")]["paper_sd_mm"] == 13.8
    assert rows[(1, "sobel")]["sd_mm"] is not None and rows[(1, "sobel")]["sd_mm"] >= 0


def test_experiment_clutter_offline_progress(tmp_path):
    r = _invoke("experiment", "clutter", "--scale", "0.03", "--detection", "offline", "--out", str(tmp_path))
    assert r.exit_code == 0, r.output
    assert "Table III" in r.stdout and "86.7%" in r.stdout
    assert "clutter" in r.stderr  # the progress bar / runtime line
    data = json.loads((tmp_path / "clutter_offline.json").read_text())
    total = data["rows"][-1]
    assert total["cartons"] == sum(s["n_cartons"] for s in data["meta"]["scenes"])
    assert 0 <= total["grasped"] <= total["detected"] <= total["cartons"]


def test_bad_input_exits_2():
    r = _invoke("experiment", "grasp", "--scale", "0")
    assert r.exit_code == 2
    r = _invoke("experiment", "grasp", "--method", "magic")
    assert r.exit_code == 2


def test_export_writes_suctionnet_views(tmp_path):
    # Scenes 100-129 are SuctionNet's test_seen split (the split follows the scene id).
    r = _invoke("export", str(EXAMPLE), str(EXAMPLE), "--out", str(tmp_path), "--scene-id", "100", "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert [v["view"] for v in data["views"]] == [0, 1]
    for v in (0, 1):
        p = tmp_path / "test_seen" / "scene_0100" / "realsense" / "suction" / f"{v:04d}.npz"
        with np.load(p) as d:
            assert d["arr_0"].shape[1] == 7 and d["arr_0"].shape[0] >= 4
    r = _invoke("export", str(tmp_path / "missing.npz"), "--out", str(tmp_path))
    assert r.exit_code == 2 and "missing.npz" in r.stderr


def test_runners_are_deterministic_and_validate():
    a = ex.run_grasp(scale=0.03, methods=("sobel",), seed=3)
    b = ex.run_grasp(scale=0.03, methods=("sobel",), seed=3)
    assert a.rows == b.rows
    assert [r["failure"] for r in a.records] == [r["failure"] for r in b.records]
    with pytest.raises(ValueError, match="scale"):
        ex.run_grasp(scale=2.0)
    with pytest.raises(ValueError, match="methods"):
        ex.run_consistency(methods=("fft",))
    with pytest.raises(ValueError, match="detection"):
        ex.run_clutter(detection="vlm")
    with pytest.raises(ValueError, match="frames"):
        ex.run_consistency(frames=1)


def test_clutter_plan_has_the_papers_size():
    plan = clutter_plan(1.0)
    assert len(plan) == 35 and sum(n for _g, n in plan) == 175
    assert sum(g == "2-4" for g, _n in plan) == 15
    assert all(2 <= n <= 4 for g, n in plan if g == "2-4") and all(5 <= n <= 8 for g, n in plan if g == "5-8")


def test_all_methods_on_one_pose():
    res = ex.run_grasp(scale=0.01, methods=("knn", "sobel", "ransac"), seed=1)
    text = ex.format_table(res)
    assert "KNN" in text and "RANSAC" in text and "Sobel" in text
    assert len(res.records) == 9
    for rec in res.records:
        assert rec["failure"] is None or rec["failure"].split(":")[0] in ("no_grasp", "seal", "lift", "detection_miss")


def test_judge_options_change_the_verdicts():
    base = _invoke("experiment", "grasp", "--scale", "0.03", "--method", "knn", "--json", "--no-progress")
    strict = _invoke("experiment", "grasp", "--scale", "0.03", "--method", "knn", "--json", "--no-progress",
                     "--lip-compliance-mm", "0.01", "--cup-tilt-deg", "1", "--vacuum-kpa", "0.5")
    assert base.exit_code == 0 and strict.exit_code == 0
    b, s = json.loads(base.stdout), json.loads(strict.stdout)
    assert s["meta"]["seal_params"]["max_ring_deviation_m"] == pytest.approx(1e-5)
    assert s["meta"]["vacuum_params"]["vacuum_kpa"] == 0.5
    assert s["rows"][-1]["sim"]["default"]["knn"]["k"] <= b["rows"][-1]["sim"]["default"]["knn"]["k"]
    assert s["rows"][-1]["sim"]["default"]["knn"]["k"] == 0  # 0.5 kPa holds 0.09 N: not even a 9 g carton at s = 2


def test_resolution_option_renders_at_1280x720():
    r = _invoke("experiment", "grasp", "--scale", "0.01", "--method", "knn", "--resolution", "1280x720",
                "--json", "--no-progress")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["meta"]["resolution"] == [1280, 720]
    with pytest.raises(ValueError, match="resolution"):
        ex.run_grasp(scale=0.01, resolution=(10, 10))


def test_param_overrides_reach_the_scorer():
    r = _invoke("experiment", "grasp", "--scale", "0.01", "--method", "sobel",
                "--param", "cup_diameter_mm=20", "--json", "--no-progress")
    assert r.exit_code == 0, r.output
    meta = json.loads(r.stdout)["meta"]
    assert meta["scoring"]["default"]["scoring_overrides"] == {"cup_diameter_m": pytest.approx(0.02)}
    # The judge seals and holds with the same 20 mm cup the scorer was given.
    assert meta["seal_params"]["cup_radius_m"] == pytest.approx(0.01)
    assert meta["vacuum_params"]["cup_diameter_m"] == pytest.approx(0.02)
    assert _invoke("experiment", "grasp", "--param", "sigma_tol").exit_code == 2
    assert _invoke("experiment", "grasp", "--param", "bogus=1").exit_code == 2


def test_judge_constants_of_another_cup_are_refused():
    from geosuction import ScoringParams
    from geosuction.evaluate.seal import SealParams

    with pytest.raises(ValueError, match="seal.cup_radius_m=0.0075 disagrees with the scoring cup"):
        ex.run_grasp(scale=0.01, methods=("sobel",), params=ScoringParams(cup_diameter_m=0.03),
                     seal=SealParams())


def test_grasp_presets_side_by_side_score_the_same_captures():
    from geosuction.params import preset

    res = ex.run_grasp(scale=0.01, methods=("sobel",), seed=2, params=ex.preset_params("both"))
    assert res.meta["presets"] == ["paper", "default"]
    by = {(r["level"], r["preset"]): r for r in res.records}
    assert len(res.records) == 3 * 2 and len(by) == 6
    text = ex.format_table(res)
    assert "sim:paper" in text and "sim:default" in text and "robot" in text
    for row in res.rows:
        assert set(row["sim"]) == {"paper", "default"} and set(row["robot"]) == {"sobel"}
    # one preset alone reproduces its column of the side-by-side run (same captures, same seeds)
    alone = ex.run_grasp(scale=0.01, methods=("sobel",), seed=2, params={"paper": preset("paper")})
    assert [(r["failure"], r["score"]) for r in alone.records] == \
        [(r["failure"], r["score"]) for r in res.records if r["preset"] == "paper"]
    with pytest.raises(ValueError, match="presets"):
        ex.preset_params("robust")
    with pytest.raises(ValueError, match="one cup"):
        ex.run_grasp(scale=0.01, methods=("sobel",), params={
            "paper": preset("paper"), "default": preset("default").replace(cup_diameter_m=0.02)})


def test_field_suite_cli_runs_in_ci_time_with_both_presets(tmp_path):
    import time

    t0 = time.perf_counter()
    r = _invoke("experiment", "grasp", "--suite", "field", "--preset", "both", "--scale", "0.01",
                "--method", "sobel", "--out", str(tmp_path), "--no-progress")
    elapsed = time.perf_counter() - t0
    assert r.exit_code == 0, r.output
    assert elapsed < 30, f"field suite at scale 0.01 took {elapsed:.1f} s"
    out = r.stdout
    assert "suite=field" in out and "sim:paper" in out and "sim:default" in out
    assert "robot" not in out.split("Field conditions")[0]  # no robot numbers for field conditions
    assert "Field conditions" in out and "mask error" in out and "camera tilt" in out
    data = json.loads((tmp_path / "grasp_field_both_gt.json").read_text())
    assert data["meta"]["resolution"] == [1280, 720] and data["meta"]["suite"] == "field"
    for rec in data["records"]:
        assert 0 <= rec["camera_tilt_deg"] <= 50 and 0.3 <= rec["camera_distance_m"] <= 0.6
        assert rec["support"] in ("conveyor", "tabletop")
        assert rec["mask_error"] in ("none", "dilate", "erode", "jitter", "bleed")
    breakdown = data["meta"]["breakdown"]
    mask_rows = [b for b in breakdown if b["condition"] == "mask error"]
    assert sum(b["sim"]["paper"]["sobel"]["n"] for b in mask_rows) == 3  # each attempt in one bin
    assert (tmp_path / "grasp_field_both_gt.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_suite_and_preset_options_are_validated():
    assert _invoke("experiment", "grasp", "--suite", "lab").exit_code == 2
    assert _invoke("experiment", "grasp", "--preset", "robust").exit_code == 2
    assert _invoke("experiment", "clutter", "--preset", "both").exit_code == 2  # one set only there
    with pytest.raises(ValueError, match="suite"):
        ex.run_grasp(scale=0.01, suite="lab")
    with pytest.raises(ValueError, match="one parameter set"):
        ex.run_clutter(scale=0.01, params=ex.preset_params("both"))


def test_consistency_with_the_paper_preset_is_labelled():
    r = _invoke("experiment", "consistency", "--scale", "0.02", "--frames", "2", "--method", "knn",
                "--preset", "paper", "--json", "--no-progress")
    assert r.exit_code == 0, r.output
    meta = json.loads(r.stdout)["meta"]
    assert meta["presets"] == ["paper"] and meta["scoring_overrides"] == {}


def test_grasp_json_from_before_the_presets_still_plots(tmp_path):
    """Figures are re-plotted from stored JSON; the shipped ones predate the sim/robot rows."""
    from geosuction.evaluate.plots import plot_result, result_from_json

    r = {"k": 1, "n": 2, "rate": 0.5, "ci95": [0.09, 0.91]}
    old = {"name": "grasp", "meta": {"methods": ["knn"], "detection": "gt", "scale": 1.0, "seed": 0},
           "rows": [{"level": lv, "knn": r, "paper_knn": r, "failures_knn": {"seal:tilt": 1}}
                    for lv in ("1", "2", "3", "all")],
           "records": [{"level": lv, "method": "knn", "fallback": lv == 2} for lv in (1, 1, 2, 3)]}
    path = tmp_path / "grasp_gt.json"
    path.write_text(json.dumps(old))
    res = result_from_json(path)
    assert res.rows[0]["level"] == 1 and res.rows[0]["sim"] == {"default": {"knn": r}}
    assert res.rows[-1]["robot"] == {"knn": r} and res.rows[-1]["fallbacks"] == {"default": {"knn": 1}}
    assert "1/2 (.50)" in ex.format_table(res)
    assert plot_result(res, tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_field_example_figure(tmp_path):
    from geosuction.evaluate.plots import plot_field_examples

    out = plot_field_examples(tmp_path / "field.png", n=1, seed=3)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
