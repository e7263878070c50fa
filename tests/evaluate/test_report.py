"""Tables, JSON, markdown and plot: every figure of every table is in the JSON."""

import json

import pytest

from scanalign.evaluate.network_steps import NetworkStep
from scanalign.evaluate.report import (
    fmt,
    method_family,
    network_steps_table,
    pair_methods_table,
    pair_tables,
    pipelines_table,
    report_json,
    sequence_tables,
    sequences_table,
    stage_times_table,
    to_jsonable,
    to_markdown,
)
from scanalign.evaluate.run import recall_panels, write_outputs
from scanalign.pipeline import StageTimes


def json_numbers(value) -> list[float]:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return []
    if isinstance(value, (int, float)):
        return [value]
    items = value.values() if isinstance(value, dict) else value
    return [n for item in items for n in json_numbers(item)]


def figure_cells(tables) -> list[str]:
    """Every cell that is a number (labels such as '0->1' or '4/4' are not)."""
    cells = []
    for table in tables:
        for row in table.rows:
            for cell in row:
                try:
                    float(cell)
                except ValueError:
                    continue
                cells.append(cell)
    return cells


def assert_every_figure_in(tables, document):
    numbers = json_numbers(json.loads(json.dumps(document)))
    formatted = set()
    for n in numbers:
        formatted.update({str(n)} | {f"{n:.{d}f}" for d in range(5)})
    cells = figure_cells(tables)
    missing = [c for c in cells if c not in formatted]
    assert not missing, f"table figures not in the JSON: {missing}"
    return cells


def test_pair_json_has_every_figure(pair_evaluation):
    tables = pair_tables(pair_evaluation)
    cells = assert_every_figure_in(tables, report_json("pairs", pair_evaluation, 0))
    assert len(cells) > 200


def test_sequence_json_has_every_figure(sequence_evaluation):
    tables = [*sequence_tables(sequence_evaluation), sequences_table([sequence_evaluation])]
    cells = assert_every_figure_in(tables, report_json("sequence", sequence_evaluation, 0))
    assert len(cells) > 30


def test_tables_cover_lights_steps_and_flow(pair_evaluation):
    titles = [t.title for t in pair_tables(pair_evaluation)]
    assert titles[0] == "Network flow (EPE px)"
    assert "Poses, all pairs (3 pairs)" in titles
    assert "Recall R@2 (%) per step size, all pairs" in titles
    for light in {r.light for r in pair_evaluation.records}:
        assert f"Poses, {light} light ({pair_evaluation.group(light).pairs} pairs)" in titles


def test_json_document(pair_evaluation):
    document = json.loads(json.dumps(report_json("pairs", pair_evaluation, 7)))
    assert document["seed"] == 7 and document["kind"] == "pairs"
    assert set(document["versions"]) >= {"scanalign", "torch", "open3d", "numpy"}
    assert "RRE" in document["definitions"]


def test_failures_become_null():
    assert to_jsonable({"a": float("inf"), 1: (float("nan"), 2.5)}) == {"a": None, "1": [None, 2.5]}
    assert fmt(None, 2) == fmt(float("inf"), 2) == "-" and fmt(0.12345, 3) == "0.123"


def test_outputs_written(pair_evaluation, tmp_path):
    paths = tmp_path / "r.json", tmp_path / "r.md", tmp_path / "r.png"
    write_outputs(pair_evaluation, 0, *paths)
    assert json.loads(paths[0].read_text())["evaluation"]["methods"][0] == "net-1step"
    markdown = paths[1].read_text()
    assert markdown.startswith(to_markdown(pair_tables(pair_evaluation)))
    assert "| net-3step+icp |" in markdown and "- RRE:" in markdown
    assert paths[2].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_recall_panels(pair_evaluation):
    panels = recall_panels(pair_evaluation)
    assert list(panels)[0] == "all pairs"
    assert len(panels["all pairs"]["icp"]) == 3


def test_a_sequence_curve_is_named_by_what_posed_it(sequence_evaluation):
    import dataclasses

    for estimator, name in (("network (w.safetensors)", "network"), ("poses file (p.json)", "poses file"),
                            ("classical: FPFH + RANSAC, ICP, pose graph", "classical")):
        panels = recall_panels(dataclasses.replace(sequence_evaluation, estimator=estimator))
        (curves,) = panels.values()
        assert list(curves) == [name]


@pytest.mark.parametrize("value, digits, text", [(1.0, 1, "1.0"), (12.3456, 2, "12.35")])
def test_fmt(value, digits, text):
    assert fmt(value, digits) == text


def test_pipelines_table_counts_views_within_one_degree(sequence_evaluation):
    import dataclasses

    n = sequence_evaluation.n_views
    good = dataclasses.replace(sequence_evaluation, trajectory=dataclasses.replace(
        sequence_evaluation.trajectory, per_view_deg={k: 0.5 for k in range(n)}), estimator="network")
    # The classical run lost view 1 and has view 2 off by 3 degrees.
    errors = {k: 0.5 for k in range(n) if k != 1} | {2: 3.0}
    bad = dataclasses.replace(sequence_evaluation, trajectory=dataclasses.replace(
        sequence_evaluation.trajectory, per_view_deg=errors), estimator="classical")
    table = pipelines_table([good, bad])
    rows = {row[1]: row for row in table.rows}
    assert rows["network"][3] == f"{n}/{n}" and rows["network"][4] == "1/1"
    assert rows["classical"][3] == f"{n - 2}/{n}" and rows["classical"][4] == "0/1"
    assert rows["network"][0] == f"{360 / n:g}"


def test_stage_times_table_takes_medians_and_the_slowest_total(sequence_evaluation):
    import dataclasses

    def run(seconds, read, joint):
        times = StageTimes(prepare=0.1, pairwise=seconds - 0.1 - joint, joint=joint)
        return dataclasses.replace(sequence_evaluation, estimator="network", seconds=seconds,
                                   read_seconds=read, times=times)

    gave_up = dataclasses.replace(sequence_evaluation, estimator="network", seconds=9.0,
                                  read_seconds=0.5, times=None)
    table = stage_times_table([run(2.0, 0.2, 0.5), run(4.0, 0.4, 1.5), gave_up])
    (row,) = table.rows
    cells = dict(zip(table.columns, row))
    assert cells["read"] == "0.40" and cells["joint"] == "1.00"  # joint: of the two that reached it
    assert cells["median total"] == "4.40" and cells["slowest total"] == "9.50"
    assert cells["sequences"] == "3"


@pytest.mark.parametrize("method, family", [
    ("net-procrustes", "network"), ("net-refined", "network"), ("fpfh", "FPFH + RANSAC"),
    ("turntable", "turntable step"), ("turntable-fixed", "turntable step"),
    ("chain", "chained odometry"), ("agreed", "agreed starts"), ("identity", "other")])
def test_method_family(method, family):
    assert method_family(method) == family


def test_pair_methods_table_counts_what_registered_each_pair(sequence_evaluation):
    import dataclasses

    pair = sequence_evaluation.pairs[0]
    methods = [("net-procrustes", True), ("net-3step", True), ("fpfh", True),
               ("turntable-fixed", True), ("chain", True), ("net-procrustes", False)]
    pairs = tuple(dataclasses.replace(pair, method=m, registered=ok) for m, ok in methods)
    table = pair_methods_table([dataclasses.replace(sequence_evaluation, pairs=pairs,
                                                    estimator="network")])
    row = dict(zip(table.columns, table.rows[0], strict=True))
    assert row["pairs"] == "6" and row["network"] == "2" and row["not registered"] == "1"
    assert (row["FPFH + RANSAC"], row["turntable step"], row["chained odometry"]) == ("1", "1", "1")
    assert row["other"] == "0"


def test_network_steps_table_groups_by_step_and_takes_the_better_pose():
    def step(n_views, three, procrustes, refined):
        return NetworkStep("s", n_views, 0, 1, {"3step": three, "procrustes": procrustes,
                                                 "refined": refined})

    table = network_steps_table([step(8, 1.0, 10.0, 2.0), step(8, 10.0, 2.0, 20.0),
                                 step(4, 30.0, 40.0, 3.0)])
    assert [row[:6] for row in table.rows] == [
        ("45", "2", "50.0", "50.0", "50.0", "100.0"),   # each pose on one pair, the better on both
        ("90", "1", "0.0", "0.0", "100.0", "0.0"),
    ]
    assert table.rows[0][6:] == ("5.50", "6.00", "11.00")  # medians
