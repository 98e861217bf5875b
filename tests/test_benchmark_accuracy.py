"""The accuracy benchmark's plumbing (singleshot6d.benchmarks.accuracy): arguments, commands, reading a
run directory and the table. No training: a run is faked by files or by a tiny subprocess."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from singleshot6d.benchmarks import accuracy
from singleshot6d.benchmarks.accuracy import (ABLATIONS, RECIPE, RunResult, format_duration, format_table,
                                              parse_args, read_run, recipe_overrides, result_name, run_variant,
                                              slug, train_command, variants)

REPO = Path(__file__).resolve().parents[1]


def fake_run(run_dir: Path, proj5=92.5, steps=(0, 49, 1234)) -> Path:
    """The files `python train.py` leaves in a run directory, with made-up values."""
    (run_dir / "csv").mkdir(parents=True)
    (run_dir / "metrics.json").write_text(json.dumps({
        "test/proj5": proj5, "test/add10": 61.25, "test/iou50": 97.0, "test/add30": 90.0,
        "val/proj5": 1.0, "best_checkpoint": str(run_dir / "checkpoints" / "best.ckpt")}))
    (run_dir / "test_summary.json").write_text(json.dumps({"poses": {"objects": {
        "kettle": {"proj_err_median_px": 2.34, "rot_err_median_deg": 1.96}}}}))
    rows = ["epoch,step,train/loss,test/proj5"] + [f"0,{s},1.0," for s in steps] + [f"1,{steps[-1]},,{proj5}"]
    (run_dir / "csv" / "metrics.csv").write_text("\n".join(rows) + "\n")
    return run_dir


def test_read_run_finds_the_test_metrics_steps_and_medians(tmp_path):
    m = read_run(fake_run(tmp_path / "run"))
    assert m == {"proj5": 92.5, "add10": 61.25, "iou50": 97.0, "median_px": 2.34, "median_deg": 1.96,
                 "steps": 1234, "best_checkpoint": str(tmp_path / "run" / "checkpoints" / "best.ckpt")}
    assert read_run(tmp_path / "missing") == {}
    nan = fake_run(tmp_path / "nan", proj5=float("nan"))
    assert "proj5" not in read_run(nan)  # NaN (no test image) is "n/a", not a number


def test_the_table(tmp_path):
    good = RunResult("recipe", tmp_path, 1539.4, 0, read_run(fake_run(tmp_path / "run")))
    failed = RunResult("no mesh views", tmp_path, 12.0, 1, {})
    table = format_table([good, failed], "AMD EPYC 7B13, 2 cores, AVX2")
    lines = table.splitlines()
    assert lines[0].startswith("| run | wall time | steps | test proj5 | add10 (ADD(-S) < 0.1 d) | iou50 |")
    assert lines[2] == ("| recipe | 25 min 39 s | 1,234 | 92.5 % | 61.2 % | 97.0 % | 2.3 px | 2.0° "
                        "| AMD EPYC 7B13, 2 cores, AVX2 |")
    assert lines[3].startswith("| no mesh views (failed: exit 1) | 12 s | n/a | n/a | n/a | n/a | n/a | n/a |")
    assert len(lines) == 4 and all(line.count("|") == 10 for line in lines)


def test_parse_args():
    args = parse_args([])
    assert args.budget_minutes == 30 and args.root == Path("data/heldout") and args.ablation is None and args.extra == []
    assert args.object == "kettle" and parse_args(["--object", "spice_jar"]).object == "spice_jar"
    with pytest.raises(SystemExit):
        parse_args(["--object", "teapot"])
    assert variants(args.ablation) == [("recipe", [])]
    args = parse_args(["--budget-minutes", "20", "--root", "/x", "--ablation", "--", "seed=3", "trainer.max_epochs=2"])
    assert (args.budget_minutes, args.root, args.ablation) == (20, Path("/x"), [])
    assert [name for name, _ in variants(args.ablation)] == list(ABLATIONS)
    assert args.extra == ["seed=3", "trainer.max_epochs=2"]
    some = parse_args(["--ablation", "recipe", "no_mesh_views"])
    assert [name for name, _ in variants(some.ablation)] == ["recipe", "no mesh views"]
    with pytest.raises(SystemExit):
        parse_args(["--ablation", "no_such_variant"])
    with pytest.raises(SystemExit):
        parse_args(["--budget-minutes", "0"])
    with pytest.raises(SystemExit):
        parse_args(["seed=3"])  # overrides only after --


def test_the_training_command(tmp_path):
    overrides = recipe_overrides(tmp_path / "set", 20, tmp_path / "runs" / "recipe", ["seed=1"])
    root = (tmp_path / "set").resolve()
    assert overrides[: len(RECIPE)] == [o.format(root=root, object="kettle", obj_id=1, symmetric="false",
                                                 camera=root / "camera.json") for o in RECIPE]
    assert f"data.root={root}" in overrides and "object.name=kettle" in overrides
    assert overrides[-3:] == ["trainer.budget_minutes=20", f"hydra.run.dir={(tmp_path / 'runs' / 'recipe').resolve()}",
                              "seed=1"]
    mine = recipe_overrides(tmp_path, 5.5, tmp_path, recipe=["experiment=other", "data.root={root}"])
    assert mine[:3] == ["experiment=other", f"data.root={tmp_path.resolve()}", "trainer.budget_minutes=5.5"]
    command = train_command(["a=1"])
    assert command == [sys.executable, str(REPO / "train.py"), "a=1"]


def test_the_spice_jar_is_trained_as_a_symmetric_object(tmp_path):
    """``--object spice_jar``: its folder and BOP id, and ``object.symmetric=true``, which the composed
    config hands to the data module as the objects to score with ADD-S."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    import singleshot6d.core.resolvers  # noqa: F401  (registers the config resolvers)

    overrides = recipe_overrides(tmp_path, 10, tmp_path / "run", object_name="spice_jar")
    assert {"object.name=spice_jar", "object.obj_id=2", "object.symmetric=true"} <= set(overrides)
    assert "object.symmetric=false" in recipe_overrides(tmp_path, 10, tmp_path / "run")
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", [o for o in overrides if not o.startswith("hydra.")])
    assert cfg.object.symmetric is True and list(cfg.data.symmetric) == ["spice_jar"] and cfg.evaluation.adds_for_symmetric
    assert result_name("spice_jar", False) == "accuracy_spice_jar" and result_name("kettle", True) == "accuracy_ablation"


def test_the_table_names_the_metric_the_runs_report(tmp_path):
    run = fake_run(tmp_path / "run")
    summary = json.loads((run / "test_summary.json").read_text())
    summary["poses"]["objects"]["kettle"]["add_metric"] = "ADD-S"
    (run / "test_summary.json").write_text(json.dumps(summary))
    metrics = read_run(run)
    assert metrics["add_metric"] == "ADD-S"
    table = format_table([RunResult("recipe", run, 60.0, 0, metrics)], "cpu")
    assert "| add10 (ADD-S < 0.1 d) |" in table.splitlines()[0]
    plain = RunResult("other", run, 60.0, 0, {**metrics, "add_metric": "ADD"})
    assert "| add10 (ADD(-S) < 0.1 d) |" in format_table([RunResult("recipe", run, 60.0, 0, metrics), plain], "cpu")


def test_run_variant_times_a_command_and_reads_its_run(tmp_path):
    run_dir = tmp_path / "runs" / "recipe"
    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); from test_benchmark_accuracy import fake_run; "
              f"from pathlib import Path; fake_run(Path({str(run_dir)!r})); print('trained')")
    result = run_variant("recipe", [sys.executable, "-c", script], run_dir, tmp_path / "runs" / "recipe.log")
    assert result.returncode == 0 and result.wall_s > 0 and result.metrics["proj5"] == 92.5
    assert "trained" in (tmp_path / "runs" / "recipe.log").read_text()
    failed = run_variant("x", [sys.executable, "-c", "raise SystemExit(3)"], tmp_path / "none", tmp_path / "x.log")
    assert failed.returncode == 3 and failed.metrics == {}


def test_main_dry_run_lists_every_variant_and_makes_nothing(tmp_path, capsys):
    assert accuracy.main(["--dry-run", "--ablation", "--root", str(tmp_path / "set"), "--runs", str(tmp_path / "r"),
                          "--", "seed=7"]) == []
    out = capsys.readouterr().out
    assert [line[2:] for line in out.splitlines() if line.startswith("# ")] == list(ABLATIONS)
    assert out.count("train.py") == len(ABLATIONS) and out.count("seed=7") == len(ABLATIONS)
    assert "data.mesh_views.mix=0" in out and not (tmp_path / "set").exists() and not (tmp_path / "r").exists()
    accuracy.main(["--dry-run", "--object", "spice_jar", "--root", str(tmp_path / "set")])
    out = capsys.readouterr().out
    assert "object.name=spice_jar" in out and "object.symmetric=true" in out


def test_main_runs_the_variants_and_prints_the_table(tmp_path, capsys, monkeypatch):
    made = []
    monkeypatch.setattr("singleshot6d.benchmarks.heldout.ensure_heldout", lambda root: made.append(root))

    def fake_command(overrides):
        run_dir = next(o.split("=", 1)[1] for o in overrides if o.startswith("hydra.run.dir="))
        script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
                  f"from test_benchmark_accuracy import fake_run; from pathlib import Path; fake_run(Path({run_dir!r}))")
        return [sys.executable, "-c", script]

    monkeypatch.setattr(accuracy, "train_command", fake_command)
    results = accuracy.main(["--root", str(tmp_path / "set"), "--runs", str(tmp_path / "runs"), "--budget-minutes", "1"])
    assert made == [tmp_path / "set"] and [r.name for r in results] == ["recipe"]
    out = capsys.readouterr().out
    assert "| recipe |" in out and "92.5 %" in out
    assert (tmp_path / "runs" / "accuracy.md").read_text().startswith("| run |")


def test_helpers():
    assert slug("no mesh views") == "no_mesh_views" and slug("demo input sizes (256)") == "demo_input_sizes_256"
    assert format_duration(45.2) == "45 s" and format_duration(1539.4) == "25 min 39 s" and format_duration(60) == "1 min 00 s"
