from scanalign.train.card import build_card, card_markdown, run_logs, wall_time_s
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
    assert card["initialised_from"] is None and "fine-tuned" not in text


def test_card_of_a_fine_tuning_run_names_its_parent(tiny_dataset, tmp_path):
    parent = train(tiny_config(tiny_dataset, tmp_path / "parent", steps=3, val_every=3))
    tuned = train(tiny_config(tiny_dataset, tmp_path / "tuned", steps=2, val_every=2,
                              init=parent / "best.safetensors"))
    card = build_card(tuned, ["scanalign train --init ..."])
    origin = card["initialised_from"]
    assert origin["step"] == 3 and origin["wall_time_s"] > 0 and len(origin["sha256"]) == 64
    assert "fine-tuned from" in card_markdown(card)
    names = [name for _, name in run_logs(tuned, card)]
    assert names == ["metrics.jsonl", "train_config.json", "parent_metrics.jsonl",
                     "parent_train_config.json"]
