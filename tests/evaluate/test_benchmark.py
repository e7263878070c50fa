"""The benchmark script at toy size: renders, evaluates, writes the table and the command."""

import json
import math

import pytest

from scanalign.evaluate.benchmark import BenchmarkConfig, command_line, main, parse_args, weights_text
from scanalign.register import network


def test_command_line_round_trips(tmp_path):
    config = BenchmarkConfig(out=tmp_path, pairs=8, ranges=((10.0, 20.0),),
                             sequences=((4, 90.0, 1),), sensor_sequences=((5, 72.0, 2),),
                             size=(64, 48), large_sequences=((8, 45.0, 1),), large_size=(96, 72),
                             seed=3, methods=("icp",))
    args = command_line(config).split()[3:]
    assert parse_args(args) == config


def test_the_large_size_keeps_its_earlier_name():
    assert parse_args(["--sensor-large-size", "96x72"]).large_size == (96, 72)


def test_toy_benchmark(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["--out", str(out), "--pairs", "2", "--ranges", "20-40,60-100", "--sequences",
            "4x90x1", "--size", "64x48", "--workers", "1", "--methods", "icp,sift-ransac"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "python -m scanalign.evaluate.benchmark --out" in printed
    # The sequences' weights, though no pair method here needs them; each folder once,
    # whatever the pipelines that align it.
    assert printed.startswith("Benchmark: 2 test pairs, 1 sequence (64x48, seed 0, weights weights_train/")
    assert "| icp |" in printed and "| 4x90-00 |" in printed
    assert "Turntable sequences: time of each stage" in printed
    # The ablation without the joint refinement, in the tables beside align's default.
    assert "| 4x90-00 | network, without joint refinement |" in printed
    document = json.loads((out / "results.json").read_text())
    assert len(document["evaluation"]["pairs"]["records"]) == 2
    assert document["command"] in printed
    assert (out / "results.md").is_file() and (out / "recall.png").is_file()
    # The issues' targets the run can decide, first; icp alone gives no network figures.
    assert printed.index("Targets of the issues") < printed.index("Poses, all pairs")
    assert {t["issue"] for t in document["targets"]} == {5}
    # The network alone on each step of the 4-view turntable, the loop pair included.
    assert "Turntable steps: the network alone, before ICP" in printed
    steps = document["evaluation"]["network_steps"]
    assert [(s["source"], s["target"]) for s in steps] == [(0, 1), (1, 2), (2, 3), (3, 0)]
    assert all(set(s["rre_deg"]) == {"3step", "procrustes", "refined"} for s in steps)
    assert main(argv) == 0   # a second run renders nothing and gives the same figures
    assert "render: 0/0" in capsys.readouterr().err
    again = json.loads((out / "results.json").read_text())
    assert errors(again) == pytest.approx(errors(document), rel=1e-9)


def errors(document) -> list:
    """Every pose error of every pair, inf for a failure (times differ from run to run;
    Open3D's threaded reductions move the last bits)."""
    return [math.inf if v is None else v for r in document["evaluation"]["pairs"]["records"]
            for o in r["outcomes"] for v in o["errors"].values()]


def test_sensor_sets_are_the_same_sequences_seen_by_a_depth_sensor(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["--out", str(out), "--pairs", "1", "--ranges", "20-40", "--sequences", "4x90x1",
            "--sensor-sequences", "4x90x1", "--sensor-large-sequences", "4x90x1",
            "--large-size", "96x72", "--size", "64x48", "--workers", "1", "--methods", "icp"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    clean, sensor, large = (out / "sequences" / name
                            for name in ("4x90-00", "4x90-sensor-00", "4x90-sensor-96x72-00"))
    made = {f: json.loads((f / "sequence.json").read_text()) for f in (clean, sensor, large)}
    for seen in (sensor, large):
        assert made[clean]["object"] == made[seen]["object"] and made[clean]["seed"] == made[seen]["seed"]
        assert made[seen]["realism"] == made[sensor]["realism"]
        assert not list(seen.glob("normal*.png"))
    assert made[sensor]["realism"]["depth_noise"] > 0 and made[clean]["realism"]["depth_noise"] == 0
    assert list(clean.glob("normal*.png"))
    assert tuple(made[large]["size"]) == (96, 72) and tuple(made[sensor]["size"]) == (64, 48)
    assert "Turntable sequences with sensor noise and holes" in printed and "| 4x90-sensor-00 |" in printed
    assert "sensor noise and holes, 96x72" in printed and "| 4x90-sensor-96x72-00 |" in printed
    document = json.loads((out / "results.json").read_text())
    assert len(document["evaluation"]["sensor_sequences"]) == 2  # network and classical
    assert len(document["evaluation"]["sensor_large_sequences"]) == 2
    # The network alone on the sensor set's steps (the large set's are not measured).
    assert "Turntable steps with sensor noise and holes: the network alone" in printed
    steps = document["evaluation"]["sensor_network_steps"]
    assert {s["sequence"] for s in steps} == {"4x90-sensor-00"} and len(steps) == 4
    assert {s["sequence"] for s in document["evaluation"]["network_steps"]} == {"4x90-00"}
    # The issues' targets are the clean sequences' alone.
    assert all("sensor" not in t["target"] for t in document["targets"])
    assert "--sensor-sequences 4x90x1" in document["command"]
    assert "--sensor-large-sequences 4x90x1 --large-size 96x72" in document["command"]


def test_large_sets_time_each_stage_and_decide_the_time_target(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["--out", str(out), "--pairs", "1", "--ranges", "20-40", "--sequences", "8x45x1",
            "--large-sequences", "8x45x1", "--large-size", "96x72", "--size", "64x48",
            "--workers", "1", "--methods", "icp"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    clean, large = (out / "sequences" / name for name in ("8x45-00", "8x45-96x72-00"))
    made = {f: json.loads((f / "sequence.json").read_text()) for f in (clean, large)}
    assert made[clean]["object"] == made[large]["object"] and made[clean]["seed"] == made[large]["seed"]
    assert tuple(made[large]["size"]) == (96, 72) and made[large]["realism"]["depth_noise"] == 0
    assert list(large.glob("normal*.png"))  # clean: the rendered normals stay
    title = "Turntable sequences at 96x72: scanalign against the classical pipeline"
    assert title in printed and f"{title}: time of each stage" in printed
    document = json.loads((out / "results.json").read_text())
    large_runs = document["evaluation"]["large_sequences"]
    assert [r["folder"] for r in large_runs] == [str(large)] * 2  # network and classical
    for run in large_runs:
        assert run["read_seconds"] > 0
        assert sum(run["times"].values()) == pytest.approx(run["seconds"], rel=1e-9)
    targets = {t["target"]: t for t in document["targets"]}
    time_target = next(t for name, t in targets.items() if name.startswith("8 x 45 deg at 96x72: slowest"))
    network = next(r for r in large_runs if r["estimator"].startswith("network"))
    slowest = network["seconds"] + network["read_seconds"]
    assert time_target["measured"] == f"{slowest:.1f}" and time_target["met"] == (slowest < 10)
    assert any(name.startswith("8 x 45 deg at 96x72: sequences with every view") for name in targets)
    assert "--large-sequences 8x45x1 --large-size 96x72" in document["command"]


def test_the_header_names_the_weights_of_the_refinement_passes(monkeypatch):
    monkeypatch.delenv(network.REFINE_WEIGHTS_ENV, raising=False)
    assert weights_text("mine.safetensors") == "weights mine.safetensors, refinement passes the same"
    monkeypatch.chdir(network.SHIPPED_WEIGHTS.parents[1])  # the repository
    shipped = weights_text(str(network.SHIPPED_WEIGHTS))
    assert shipped.endswith("refinement passes weights_train/refine.safetensors")
    monkeypatch.chdir("/")
    assert weights_text(str(network.SHIPPED_WEIGHTS)).endswith(
        f"refinement passes {network.SHIPPED_REFINE_WEIGHTS.relative_to('/')}")
