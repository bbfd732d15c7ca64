"""A checkpoint says what it was trained on, and is never scored on a plant it has seen."""

from __future__ import annotations

from pathlib import Path

from sslnbv.learning.checkpoint import load_checkpoint
from test_cli import invoke


def test_a_checkpoint_refuses_its_training_plants(tmp_path, toy_objs):
    seen, unseen = toy_objs
    run, tuned = tmp_path / "run", tmp_path / "tuned"
    code, out = invoke("train", "--preset", "tiny", "--plants", seen, "--out", run)
    assert code == 0, out
    prov = load_checkpoint(run / "checkpoint.pt")["provenance"]
    assert prov["plants"] == prov["plants_seen"] == [Path(seen).stem]
    args = ("evaluate", "--planner", "sslnbv", "--checkpoint", run / "checkpoint.pt",
            "--reps", "1", "--out", tmp_path / "e")
    code, out = invoke(*args, "--plants", seen)
    assert code == 2 and "was trained on toy1" in out and "--allow-seen-plants" in out
    code, out = invoke(*args, "--plants", seen, "--allow-seen-plants")
    assert code == 0, out
    code, out = invoke(*args, "--plants", unseen)
    assert code == 0, out
    # fine-tuning on the other plant: the network has now seen both
    code, out = invoke("train", "--preset", "tiny", "--plants", unseen, "--init",
                       run / "checkpoint.pt", "--out", tuned)
    assert code == 0, out
    prov = load_checkpoint(tuned / "checkpoint.pt")["provenance"]
    assert prov["plants"] == ["toy2"] and prov["plants_seen"] == ["toy1", "toy2"]
    code, out = invoke(*args[:4], tuned / "checkpoint.pt", *args[5:], "--plants", unseen)
    assert code == 2 and "toy2" in out
