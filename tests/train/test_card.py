import json
import sys

from scanalign.train.card import build_card, card_markdown, run_logs, wall_time_s
from scanalign.train.card import main as card_main
from scanalign.train.loop import train
from tests.train.conftest import tiny_config


def test_wall_time_adds_the_segments_of_a_resumed_run():
    records = [{"elapsed_s": 1.0}, {"elapsed_s": 5.0}, {"validation": {}}, {"elapsed_s": 2.0},
               {"elapsed_s": 3.5}]
    assert wall_time_s(records) == 8.5


def test_card_is_built_from_the_run_files(tiny_dataset, tmp_path):
    run = train(tiny_config(tiny_dataset, tmp_path / "run", steps=2, val_every=2))
    card = build_card(run, ["scanalign train --steps 2"])
    assert card["steps_trained"] == 2 and card["best_step"] == 2
    assert card["dataset"]["generator"] == "scanalign.synth"
    assert set(card["validation_at_best_step"]) >= {"epe", "ae_3step", "rot_procrustes"}
    assert len(card["sha256"]) == 64 and card["network_size"] == "64x48"
    text = card_markdown(card, "| a | b |")
    assert "scanalign train --steps 2" in text and card["sha256"] in text and text.endswith("| a | b |\n")
    assert card["initialised_from"] == [] and "fine-tuned" not in text
    assert "reprojected" not in text


def test_card_says_which_share_of_the_samples_was_reprojected(tiny_dataset, tmp_path):
    run = train(tiny_config(tiny_dataset, tmp_path / "run", steps=2, val_every=2,
                            reprojected_fraction=0.5))
    card = build_card(run, ["scanalign train --reprojected-fraction 0.5"])
    assert card["train_config"]["reprojected_fraction"] == 0.5
    assert "50 % of the samples reprojected pairs" in card_markdown(card)


def test_card_of_a_fine_tuning_run_names_its_parent(tiny_dataset, tmp_path):
    parent = train(tiny_config(tiny_dataset, tmp_path / "parent", steps=3, val_every=3))
    tuned = train(tiny_config(tiny_dataset, tmp_path / "tuned", steps=2, val_every=2,
                              init=parent / "best.safetensors"))
    card = build_card(tuned, ["scanalign train --init ..."])
    [origin] = card["initialised_from"]
    assert origin["step"] == 3 and origin["wall_time_s"] > 0 and len(origin["sha256"]) == 64
    assert "fine-tuned from" in card_markdown(card)
    names = [name for _, name in run_logs(tuned, card)]
    assert names == ["metrics.jsonl", "train_config.json", "parent_metrics.jsonl",
                     "parent_train_config.json"]


def test_card_follows_the_whole_lineage_of_fine_tuning(tiny_dataset, tmp_path):
    first = train(tiny_config(tiny_dataset, tmp_path / "first", steps=3, val_every=3))
    second = train(tiny_config(tiny_dataset, tmp_path / "second", steps=2, val_every=2,
                               init=first / "best.safetensors"))
    third = train(tiny_config(tiny_dataset, tmp_path / "third", steps=2, val_every=2,
                              init=second / "best.safetensors"))
    card = build_card(third, ["scanalign train --init ..."])
    assert [a["step"] for a in card["initialised_from"]] == [2, 3]
    assert [a["folder"] for a in card["initialised_from"]] == [str(second), str(first)]
    sources = dict((name, source) for source, name in run_logs(third, card))
    assert sources["parent_parent_metrics.jsonl"] == first / "metrics.jsonl"
    assert sources["parent_train_config.json"] == second / "config.json"
    assert "which was fine-tuned from" in card_markdown(card)


def test_card_written_over_the_weights_it_was_fine_tuned_from_keeps_the_parent_logs(
        tiny_dataset, tmp_path, monkeypatch):
    shipped = tmp_path / "weights_train"
    first = train(tiny_config(tiny_dataset, tmp_path / "first", steps=3, val_every=3))
    monkeypatch.setattr(sys, "argv", ["card", str(first), str(shipped), "--command", "a"])
    card_main()
    second = train(tiny_config(tiny_dataset, tmp_path / "second", steps=2, val_every=2,
                               init=shipped / "flow2pose.safetensors"))
    monkeypatch.setattr(sys, "argv", ["card", str(second), str(shipped), "--command", "b"])
    card_main()
    assert (shipped / "parent_metrics.jsonl").read_bytes() == (first / "metrics.jsonl").read_bytes()
    assert (shipped / "metrics.jsonl").read_bytes() == (second / "metrics.jsonl").read_bytes()
    assert ((shipped / "flow2pose.safetensors").read_bytes()
            == (second / "best.safetensors").read_bytes())
    # Written again (say, with a benchmark): the lineage and the parent's log stay right
    # although the parent's weights and log in `shipped` were replaced by the second run's.
    monkeypatch.setattr(sys, "argv", ["card", str(second), str(shipped), "--command", "b"])
    card_main()
    [parent] = json.loads((shipped / "card.json").read_text())["initialised_from"]
    assert parent["step"] == 3
    assert (shipped / "parent_metrics.jsonl").read_bytes() == (first / "metrics.jsonl").read_bytes()
    # A third run from the shipped weights: the shipped card's own lineage and logs move
    # one generation up.
    third = train(tiny_config(tiny_dataset, tmp_path / "third", steps=2, val_every=2,
                              init=shipped / "flow2pose.safetensors"))
    monkeypatch.setattr(sys, "argv", ["card", str(third), str(shipped), "--command", "c"])
    card_main()
    lineage = json.loads((shipped / "card.json").read_text())["initialised_from"]
    assert [a["step"] for a in lineage] == [2, 3] and not {"log", "config"} & set(lineage[1])
    assert (shipped / "parent_metrics.jsonl").read_bytes() == (second / "metrics.jsonl").read_bytes()
    assert ((shipped / "parent_parent_metrics.jsonl").read_bytes()
            == (first / "metrics.jsonl").read_bytes())


def test_lineage_ends_at_a_parent_replaced_since_and_never_loops(tiny_dataset, tmp_path):
    shipped = tmp_path / "weights_train"
    first = train(tiny_config(tiny_dataset, tmp_path / "first", steps=3, val_every=3))
    shipped.mkdir()
    (shipped / "flow2pose.safetensors").write_bytes((first / "best.safetensors").read_bytes())
    (shipped / "train_config.json").write_bytes((first / "config.json").read_bytes())
    second = train(tiny_config(tiny_dataset, tmp_path / "second", steps=2, val_every=2,
                               init=shipped / "flow2pose.safetensors"))
    recorded = json.loads((second / "config.json").read_text())["init_sha256"]
    assert recorded == build_card(first, [])["sha256"]
    # The shipped file is replaced by the second run's weights and config, whose init
    # names that very path: the lineage must stop there, not follow it round.
    (shipped / "flow2pose.safetensors").write_bytes((second / "best.safetensors").read_bytes())
    (shipped / "train_config.json").write_bytes((second / "config.json").read_bytes())
    [parent] = build_card(second, [])["initialised_from"]
    assert parent["sha256"] == recorded and parent["step"] is None
    assert "replaced since" in card_markdown(build_card(second, []))
