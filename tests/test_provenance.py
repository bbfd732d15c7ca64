"""A checkpoint says what it was trained on, and is never scored on a plant it has seen."""

from __future__ import annotations

from pathlib import Path

import pytest

from sslnbv.learning.checkpoint import load_checkpoint
from test_cli import invoke


@pytest.mark.slow  # trains twice, evaluates on S1 four times
def test_a_checkpoint_refuses_its_training_plants(tmp_path, toy_objs):
    seen, unseen = toy_objs
    run, tuned = tmp_path / "run", tmp_path / "tuned"
    code, out = invoke("train", "--preset", "tiny", "--plants", seen, "--out", run)
    assert code == 0, out
    prov = load_checkpoint(run / "checkpoint.pt")["provenance"]
    assert prov["plants"] == prov["plants_seen"] == [Path(seen).stem]
    assert prov["fold"] is None  # chosen plants, no fold's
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


def test_a_copy_made_by_git_archive_knows_its_commit(tmp_path):
    """Runs from a copy of ``src`` outside git still record their code's commit."""
    import subprocess
    import sys

    from sslnbv.files import COMMIT_STAMP, stamped_commit

    repo = Path(__file__).resolve().parents[1]
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                          text=True, check=True).stdout.strip()
    archive = subprocess.run(["git", "archive", "HEAD", "src"], cwd=repo,
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp_path)], input=archive, check=True)
    code = "from sslnbv.files import git_commit; print(git_commit())"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, check=True, env={"PYTHONPATH": str(tmp_path / "src")})
    assert out.stdout.strip() == head
    # the checkout's own stamp is the placeholder: no commit read from it
    assert stamped_commit(repo / "src" / "sslnbv" / COMMIT_STAMP) is None
