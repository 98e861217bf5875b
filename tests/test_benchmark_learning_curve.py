"""The learning curve (singleshot6d.benchmarks.learning_curve): the trends recover known curves, the
points are kept one run at a time and never twice, the table and the plot. No training: a run is faked
by a tiny subprocess that writes a run directory."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from singleshot6d.benchmarks import accuracy, learning_curve as lc


def test_the_logistic_trend_recovers_a_known_curve_and_where_it_crosses():
    a, b = -6.0, 1.5  # p = 1 / (1 + exp(-(a + b ln x)))
    x = np.array([5.0, 10, 30, 90, 300])
    p = 1 / (1 + np.exp(-(a + b * np.log(x))))
    fa, fb = lc.fit_logistic(x, p, n=10_000)
    assert fa == pytest.approx(a, abs=1e-3) and fb == pytest.approx(b, abs=1e-3)
    assert lc.crossing(fa, fb, 0.5) == pytest.approx(math.exp(-a / b), rel=1e-3)  # 54.6
    x90 = lc.crossing(fa, fb, 0.9)
    assert 1 / (1 + math.exp(-(a + b * math.log(x90)))) == pytest.approx(0.9, abs=1e-4)
    assert lc.crossing(1.0, -0.5, 0.5) == math.inf  # a falling trend never gets there
    with pytest.raises(ValueError, match="two positive x"):
        lc.fit_logistic([30, 30], [0.1, 0.2], 150)


def test_zero_and_all_images_stay_finite_in_the_logistic_trend():
    assert np.isfinite(lc.logit(np.array([0.0, 1.0]), 150)).all()
    assert lc.logit(np.array([0.0]), 150)[0] == pytest.approx(math.log((0.5 / 150) / (1 - 0.5 / 150)))


def test_the_power_trend_recovers_a_known_curve():
    x = np.array([10.0, 30, 90])
    c, k = lc.fit_power(x, 200 * x ** -0.7)
    assert c == pytest.approx(200) and k == pytest.approx(-0.7)
    with pytest.raises(ValueError, match="positive"):
        lc.fit_power([10, 30], [5.0, 0.0])


def point(hours, budget, seed, proj5, median, file="t.pt"):
    return {"trunk": {"file": file if hours else None, "sha256": f"sha{hours}" if hours else None, "hours": hours},
            "budget_minutes": budget, "seed": seed, "object": "kettle", "test_images": 150,
            "metrics": {"proj5": proj5, "add10": 1.0, "iou50": 50.0, "median_px": median, "median_deg": 30.0,
                        "steps": 1000}, "processor": "AMD EPYC", "date": "2026-12-24"}


def curve_points():
    return [point(0, 30, 0, 0.0, 229.0), point(1.75, 30, 0, 4.7, 11.5), point(6.0, 30, 0, 20.0, 6.0),
            point(6.0, 30, 1, 24.0, 5.5), point(6.0, 10, 0, 2.0, 15.0), point(6.0, 90, 0, 45.0, 3.5)]


def test_the_curves_choose_their_points_and_fit_rising_trends():
    pts = [*curve_points(), {**point(6.0, 30, 0, 90.0, 1.0), "object": "spice_jar"}]  # another object's curve
    budget, key = lc.series(pts, "budget", "kettle")
    assert key == "budget_minutes" and {p["trunk"]["hours"] for p in budget} == {6.0} and len(budget) == 4
    pre, key = lc.series(pts, "pretraining", "kettle")
    assert key == "hours" and {p["budget_minutes"] for p in pre} == {30} and len(pre) == 4
    by_budget, by_pretraining = lc.trends(pts, "kettle")
    assert by_budget["points"] == 4 and by_pretraining["points"] == 3  # from scratch has no ln x
    for t in (by_budget, by_pretraining):
        assert t["logistic"][1] > 0 and t["power"][1] < 0  # proj5 rises, the error falls
        assert 0 < t["levels"][0.5] < t["levels"][0.9] < math.inf
    assert by_budget["levels"][0.5] > 30  # proj5 is 20–24 % at 30 minutes


def test_a_curve_with_one_x_has_no_trend_and_the_table_says_so():
    text = lc.format_table([point(1.75, 30, 0, 4.7, 11.5)])
    assert "| t.pt (1.75 h) | 30 min | 0 | kettle | 1,000 | 4.7 % |" in text
    assert "no trend yet" in text


def test_the_table_orders_the_points_and_names_the_levels():
    text = lc.format_table(curve_points())
    rows = [r for r in text.splitlines() if r.startswith("| ") and "min |" in r]
    assert rows[0].startswith("| none (from scratch) | 30 min") and rows[-1].startswith("| t.pt (6.00 h) | 90 min")
    assert "50% at" in text and "90% at" in text and "(extrapolated)" in text


def test_the_plot_writes_a_picture(tmp_path):
    out = lc.plot(curve_points(), tmp_path / "curve.png")
    assert out.stat().st_size > 20_000


def test_a_point_is_kept_once(tmp_path):
    points = lc.add_point(lc.read_points(tmp_path / "p.json"), point(6.0, 30, 0, 20.0, 6.0), tmp_path / "p.json")
    with pytest.raises(ValueError, match="another seed"):
        lc.add_point(points, point(6.0, 30, 0, 99.0, 1.0), tmp_path / "p.json")
    assert len(lc.add_point(points, point(6.0, 30, 1, 20.0, 6.0), tmp_path / "p.json")["points"]) == 2
    (tmp_path / "old.json").write_text(json.dumps({"format": "x", "points": []}))
    with pytest.raises(ValueError, match="old.json"):
        lc.read_points(tmp_path / "old.json")


def test_run_trains_the_recipe_from_the_trunk_and_keeps_the_point(tmp_path, monkeypatch):
    monkeypatch.setattr("singleshot6d.benchmarks.heldout.ensure_heldout", lambda root: None)
    commands = []

    def fake_command(overrides):
        commands.append(overrides)
        run_dir = next(o.split("=", 1)[1] for o in overrides if o.startswith("hydra.run.dir="))
        script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
                  "from test_benchmark_accuracy import fake_run; from pathlib import Path; "
                  f"fake_run(Path({run_dir!r}))")
        return [sys.executable, "-c", script]

    monkeypatch.setattr(accuracy, "train_command", fake_command)
    trunk = tmp_path / "trunk.pt"
    torch.save({"w": torch.zeros(2)}, trunk)
    args = ["--points", str(tmp_path / "points.json"), "run", "--trunk", str(trunk), "--trunk-hours", "6",
            "--budget-minutes", "1", "--seed", "1", "--root", str(tmp_path / "set"), "--runs", str(tmp_path / "runs")]
    assert lc.main(args) == 0
    assert f"model.init_weights={trunk}" in commands[0] and "seed=1" in commands[0]
    assert "trainer.budget_minutes=1" in commands[0] and "experiment=custom_cpu" in commands[0]
    kept = json.loads((tmp_path / "points.json").read_text())["points"]
    assert len(kept) == 1 and kept[0]["trunk"]["hours"] == 6 and Path(kept[0]["trunk"]["file"]).name == "trunk.pt"
    assert kept[0]["metrics"]["proj5"] == 92.5 and kept[0]["metrics"]["median_px"] == pytest.approx(2.34)
    assert kept[0]["command"].startswith("python train.py experiment=custom_cpu")
    with pytest.raises(ValueError, match="already holds"):  # refused before a second run
        lc.main(args)
    assert len(commands) == 1
    assert lc.main(["--points", str(tmp_path / "points.json"), "run", "--trunk", "none", "--budget-minutes", "1",
                    "--root", str(tmp_path / "set"), "--runs", str(tmp_path / "runs")]) == 0
    assert "model.init_weights=null" in commands[1]


def test_run_needs_the_trunk_hours(capsys):
    with pytest.raises(SystemExit):
        lc.parse_args(["run", "--trunk", "x.pt"])
    assert "--trunk-hours" in capsys.readouterr().err
