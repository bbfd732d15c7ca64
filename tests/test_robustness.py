"""Issue 13, tried as a hostile user would: nothing lost, nothing silent.

Every bad input ends in one line naming what was wrong and exit code 2, before any work;
a run directory belongs to one process; nothing is silently replaced or left behind.
"""

from __future__ import annotations

import errno

import pytest

from conftest import TRAIN, assert_one_line_error, held_elsewhere, invoke
from sslnbv.learning.checkpoint import load_checkpoint


# -- 1. a run directory is owned by one process -------------------------------------------
def test_a_second_train_into_a_held_run_dir_exits_2_naming_the_owner(tmp_path):
    run = tmp_path / "run"
    with held_elsewhere(run) as pid:
        code, out = invoke(*TRAIN, "--out", run)
    assert_one_line_error(code, out, f"pid {pid}", "in use")
    assert not (run / "metrics.csv").exists()


# -- 2. no silent replacement of a trained run --------------------------------------------
def test_train_refuses_a_run_dir_unless_resume_or_overwrite(run_copy):
    before = (run_copy / "checkpoint.pt").read_bytes()
    code, out = invoke(*TRAIN, "--out", run_copy)
    assert_one_line_error(code, out, "already holds a run", "resume it", "overwrite it")
    assert (run_copy / "checkpoint.pt").read_bytes() == before
    code, out = invoke(*TRAIN, "--out", run_copy, "--resume", "--overwrite")
    assert_one_line_error(code, out, "choose one")
    code, out = invoke(*TRAIN, "--out", run_copy, "--overwrite", "--seed", "7")
    assert code == 0, out
    assert load_checkpoint(run_copy / "checkpoint.pt")["extra"]["rng_seed"] == 7


# -- 3. a plant that yields no points is an error before the run --------------------------
@pytest.mark.parametrize("command", [  # one check of every candidate view, each command
    ("scan", "--views", "0,11", "--plant"),
    pytest.param(("evaluate", "--planner", "random", "--reps", "1", "--out", "{tmp}/e",
                  "--plants"), marks=pytest.mark.slow),
    ("train", "--preset", "tiny", "--out", "{tmp}/t", "--plants"),
    pytest.param(("collect", "--poses", "1", "--out", "{tmp}/c", "--plants"),
                 marks=pytest.mark.slow),
])
def test_a_metre_mesh_read_as_mm_is_an_error_with_both_sizes(command, metre_obj, tmp_path):
    args = [a.format(tmp=tmp_path) for a in command]
    code, out = invoke(*args, metre_obj, "--units", "mm")
    assert_one_line_error(code, out, "yields no points", "x 0.00016 m", "workspace 0.7 x",
                          "check units (m or mm)")
    assert not (tmp_path / "t" / "metrics.csv").exists()
    assert not (tmp_path / "e" / "summary.json").exists()


# -- 4. counts that make no sense ------------------------------------------------------------
@pytest.mark.parametrize("args, option", [
    (("train", *TRAIN[1:-1], "-5", "--out", "{tmp}/r"), "--iterations"),
    (("train", "--method", "pcnbv", *TRAIN[1:-1], "-5", "--out", "{tmp}/r"), "--iterations"),
    (("collect", "--plants", "toy", "--poses", "0", "--out", "{tmp}/r"), "--poses"),
    (("collect", "--plants", "toy", "--poses", "-2", "--out", "{tmp}/r"), "--poses"),
    (("evaluate", "--planner", "random", "--workers", "-2", "--out", "{tmp}/r"), "--workers"),
    (("evaluate", "--planner", "random", "--reps", "0", "--out", "{tmp}/r"), "--reps"),
    (("scan", "--plant", "toy", "--views", "0", "--seed", "-1"), "--seed"),
    (("scan", "--plant", "toy", "--views", "0,33"), "--views 33"),
    (("scan", "--plant", "toy", "--views", "0", "--units", "cm"), "--units"),
])
def test_a_count_out_of_range_fails_before_any_work(args, option, tmp_path):
    code, out = invoke(*[a.format(tmp=tmp_path) for a in args])
    assert_one_line_error(code, out, option)
    assert not (tmp_path / "r").exists()


# -- 5. OS errors are one line with the file and the fix ----------------------------------
def test_out_naming_a_file_is_one_line(tmp_path):
    a_file = tmp_path / "not-a-dir"
    a_file.write_text("x")
    code, out = invoke(*TRAIN, "--out", a_file)
    assert_one_line_error(code, out, str(a_file), "is a file")
    for args in (("collect", "--plants", "toy", "--poses", "1"),
                 ("evaluate", "--planner", "random", "--plants", "toy", "--reps", "1"),
                 ("experiment", "s1", "--budget", "tiny")):
        code, out = invoke(*args, "--out", a_file)
        assert_one_line_error(code, out, str(a_file), "is a file")


@pytest.mark.parametrize("number, words", [(errno.EROFS, "read-only"),
                                           (errno.ENOSPC, "disk is full")])
def test_a_read_only_or_full_disk_is_one_line(number, words, tmp_path, monkeypatch):
    import sslnbv.geometry.cloud as cloud

    def refuse(path, *args, **kwargs):
        raise OSError(number, "simulated", str(path))

    monkeypatch.setattr(cloud, "open", refuse, raising=False)  # the OS refuses the write
    target = tmp_path / "fused.ply"
    code, out = invoke("scan", "--plant", "toy", "--views", "0", "--out", target)
    assert_one_line_error(code, out, f"{target}.tmp", words)


def test_a_full_disk_during_a_checkpoint_is_one_line(tmp_path, monkeypatch):
    import sslnbv.learning.checkpoint as checkpoint

    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(checkpoint, "open", full, raising=False)
    code, out = invoke(*TRAIN, "--out", tmp_path / "run")
    assert code == 2 and "Traceback" not in out, out
    last = out.splitlines()[-1]  # after the progress bar of the training done
    assert last.startswith("error: ") and ".checkpoint.pt.tmp-" in last and "disk is full" in last
    assert not list((tmp_path / "run").glob(".checkpoint.pt.tmp-*"))


def test_a_truncated_plant_cache_entry_is_rebuilt_with_a_warning(tmp_path, monkeypatch,
                                                                 caplog):
    import numpy as np

    from sslnbv.world.plants import build_plant, plant_cache_dir

    monkeypatch.setenv("SSLNBV_CACHE", str(tmp_path))
    fresh = build_plant("P1")
    (entry,) = plant_cache_dir().iterdir()
    entry.write_bytes(entry.read_bytes()[:1000])
    rebuilt = build_plant("P1")
    assert "corrupt" in caplog.text and entry.name in caplog.text
    assert np.array_equal(rebuilt.vertices, fresh.vertices)
    assert np.array_equal(np.load(entry)["triangles"], fresh.triangles)  # intact again


def test_resume_with_another_candidate_set_is_one_line(run_copy, tmp_path):
    views = tmp_path / "views.txt"
    views.write_text("0.6 0 0.25 0.5 -0.5 0.5 -0.5\n-0.6 0 0.25 -0.5 -0.5 0.5 0.5\n")
    code, out = invoke(*TRAIN, "--out", run_copy, "--resume", "--views-file", views)
    assert_one_line_error(code, out, "trained on 33 candidate views", "has 2")


# -- 6. checkpoints: not one, corrupt, another format ----------------------------------------
def test_a_text_file_as_a_checkpoint_is_one_line(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("e\n" * 200)
    code, out = invoke("evaluate", "--planner", "sslnbv", "--plants", "toy", "--reps", "1",
                       "--checkpoint", text, "--out", tmp_path / "e")
    assert_one_line_error(code, out, str(text), "not an sslnbv checkpoint")


def test_checksum_and_format_mismatches_are_one_line(run_copy, tmp_path):
    path = run_copy / "checkpoint.pt"
    raw = bytearray(path.read_bytes())
    flipped = tmp_path / "flipped.pt"
    raw[-100] ^= 0xFF
    flipped.write_bytes(bytes(raw))
    code, out = invoke("evaluate", "--planner", "sslnbv", "--plants", "toy", "--reps", "1",
                       "--checkpoint", flipped, "--out", tmp_path / "e")
    assert_one_line_error(code, out, "checksum does not match")
    future = tmp_path / "future.pt"
    future.write_bytes(path.read_bytes().replace(b"SSLNBV-CHECKPOINT 2 ", b"SSLNBV-CHECKPOINT 9 ",
                                                 1))
    code, out = invoke(*TRAIN, "--init", future, "--out", tmp_path / "t")
    assert_one_line_error(code, out, "checkpoint format 9")


# -- 7. nothing left behind ---------------------------------------------------------------------
def test_stale_temporaries_of_a_killed_writer_are_removed_on_the_next_start(run_copy):
    stale = run_copy / ".checkpoint.pt.tmp-99999"
    stale.write_bytes(b"half a checkpoint")
    code, out = invoke(*TRAIN, "--out", run_copy, "--resume", "--iterations", "3")
    assert code == 0, out
    assert not stale.exists()
    assert sorted(p.name for p in run_copy.iterdir()) == [".lock", "checkpoint.pt", "job.json",
                                                           "metrics.csv"]


def test_scan_out_naming_a_folder_leaves_nothing(tmp_path):
    folder = tmp_path / "clouds"
    folder.mkdir()
    code, out = invoke("scan", "--plant", "toy", "--views", "0", "--out", folder)
    assert_one_line_error(code, out, str(folder), "PLY file name")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clouds"]


# -- 8. messages name the right thing, before any set-up ------------------------------------
def test_an_empty_views_file_says_it_is_empty(tmp_path):
    views = tmp_path / "views.json"
    views.write_text("  \n")
    code, out = invoke("scan", "--plant", "toy", "--views", "0", "--views-file", views)
    assert_one_line_error(code, out, str(views), "is empty")


@pytest.mark.parametrize("args, needles", [
    (("evaluate", "--planner", "random", "--dataset", "{tmp}/nowhere", "--out", "{tmp}/e"),
     ("{tmp}/nowhere", "does not exist")),
    (("train", "--preset", "tiny", "--dataset", "{tmp}/nowhere", "--out", "{tmp}/t"),
     ("{tmp}/nowhere", "does not exist")),
    (("evaluate", "--planner", "nope", "--out", "{tmp}/e"), ("unknown planner 'nope'",)),
    (("evaluate", "--planner", "random", "--plants", "{tmp}/missing.obj", "--out", "{tmp}/e"),
     ("{tmp}/missing.obj", "not found")),
])
def test_bad_names_are_reported_first_and_alone(args, needles, tmp_path):
    code, out = invoke(*[a.format(tmp=tmp_path) for a in args])
    assert_one_line_error(code, out, *[n.format(tmp=tmp_path) for n in needles])


# -- the traceback of a reported error ----------------------------------------------------------
def test_the_traceback_goes_to_the_log_and_debug_shows_it(tmp_path, monkeypatch):
    from sslnbv.files import error_log_path

    monkeypatch.setenv("SSLNBV_CACHE", str(tmp_path))
    code, out = invoke("scan", "--plant", "T99", "--views", "0")
    assert_one_line_error(code, out, "unknown plant")
    assert "Traceback" in error_log_path().read_text()
    code, out = invoke("--debug", "scan", "--plant", "T99", "--views", "0")
    assert code == 2 and "Traceback" in out and "unknown plant" in out.splitlines()[-1]


# -- a shipped network put into a run directory stands as a finished stage ----------------
@pytest.fixture
def shipped_run(tiny_run, tmp_path):
    """A run directory holding only an exported (weights-only) copy of ``tiny_run``."""
    from sslnbv.learning.pretrained import export_network

    card = {"network": "tiny", "test_plants": [], "test_result": {}}
    run = tmp_path / "shipped"
    run.mkdir()
    export_network(tiny_run / "checkpoint.pt", "checkpoint", card, out_dir=run)
    return run


def test_a_weights_only_network_of_the_asked_run_is_kept_as_finished(shipped_run):
    before = (shipped_run / "checkpoint.pt").read_bytes()
    code, out = invoke(*TRAIN, "--out", shipped_run, "--resume")
    assert code == 0, out
    assert (shipped_run / "checkpoint.pt").read_bytes() == before  # nothing trained
    assert not (shipped_run / "metrics.csv").exists()


@pytest.mark.parametrize(("change", "needles"), [
    (("--iterations", "3"), ("weights only", "trained 2 of the 3", "with init")),
    (("--iterations", "2", "--label", "count"),
     ("sslnbv (label 'share', plants toy)", "not the sslnbv (label 'count'")),
    (("--iterations", "2", "--plants", "T1"), ("plants toy)", "plants T1)")),
])
def test_a_weights_only_network_of_another_run_is_refused(shipped_run, change, needles):
    args = [a for a in TRAIN if a not in ("--iterations", "2")]
    if "--plants" in change:
        args = [a for a in args if a not in ("--plants", "toy")]
    code, out = invoke(*args, *change, "--out", shipped_run, "--resume")
    assert_one_line_error(code, out, *needles)
