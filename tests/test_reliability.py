"""Issue 37: one run-directory protocol, values checked where they are declared, provenance
that cannot be rewritten. Each test names the issue's item it covers."""

from __future__ import annotations

import json
import shutil

import pytest
import trimesh

from conftest import TRAIN, assert_one_line_error, held_elsewhere, invoke
from sslnbv.learning.checkpoint import load_checkpoint

EVAL = ("evaluate", "--plants", "toy", "--workers", "1")


def _aside(run):
    return list(run.glob(".replaced-*"))


# -- 1. --overwrite replaces the old run only once the new one can start ------------------
def test_1_an_overwrite_that_cannot_start_keeps_the_old_run(run_copy, metre_obj):
    before = (run_copy / "checkpoint.pt").read_bytes()
    code, out = invoke(*TRAIN[:-4], "--iterations", "2", "--overwrite", "--plants", metre_obj,
                       "--units", "mm", "--out", run_copy)
    assert_one_line_error(code, out, "yields no points")
    assert (run_copy / "checkpoint.pt").read_bytes() == before
    assert (run_copy / "metrics.csv").is_file() and not _aside(run_copy)


def test_1_an_overwrite_that_fails_on_the_way_puts_the_old_run_back(run_copy, monkeypatch):
    import sslnbv.learning.train as train

    def broken(cfg, factory, out_dir, *args, **kwargs):
        (out_dir / "metrics.csv").write_text("iteration\n")
        raise OSError(28, "No space left on device", str(out_dir / "checkpoint.pt"))

    monkeypatch.setattr(train, "train_sslnbv", broken)
    before = (run_copy / "checkpoint.pt").read_bytes()
    metrics = (run_copy / "metrics.csv").read_text()
    code, out = invoke(*TRAIN, "--overwrite", "--seed", "3", "--out", run_copy)
    assert code == 2, out
    assert (run_copy / "checkpoint.pt").read_bytes() == before
    assert (run_copy / "metrics.csv").read_text() == metrics and not _aside(run_copy)


# -- 7. --overwrite replaces every file of the old run, its snapshots too -----------------
def test_7_overwrite_removes_the_old_runs_snapshots(run_copy):
    shutil.copy(run_copy / "checkpoint.pt", run_copy / "checkpoint-1.pt")
    (run_copy / "notes.txt").write_text("mine")  # not a run's file: left alone
    code, out = invoke(*TRAIN, "--overwrite", "--seed", "7", "--out", run_copy)
    assert code == 0, out
    assert not (run_copy / "checkpoint-1.pt").exists() and not _aside(run_copy)
    assert (run_copy / "notes.txt").read_text() == "mine"
    assert load_checkpoint(run_copy / "checkpoint.pt")["extra"]["rng_seed"] == 7


# -- 2. evaluate refuses another job's results, replaces them only with overwrite -------------
@pytest.mark.slow  # four evaluations of S1 (the refusal alone: test_cli, test_crossval)
def test_2_evaluate_refuses_to_mix_another_jobs_results(tmp_path, small_s1):
    out = tmp_path / "E"
    code, text = invoke(*EVAL, "--planner", "random", "--reps", "2", "--out", out)
    assert code == 0, text
    records = (out / "records.jsonl").read_text()
    code, text = invoke(*EVAL, "--planner", "predefined", "--reps", "1", "--out", out)
    assert_one_line_error(code, text, str(out), "another evaluate job", "planner",
                          "overwrite")
    assert (out / "records.jsonl").read_text() == records
    code, text = invoke(*EVAL, "--planner", "random", "--reps", "3", "--out", out)  # resumes
    assert code == 0, text
    from sslnbv.evaluation.crossval import evaluate_planner
    from sslnbv.world.scenarios import get_scenario

    summary = evaluate_planner(get_scenario("s1"), "predefined", out, plants=("toy",), reps=1,
                               workers=1, overwrite=True)
    assert summary["planner"] == "predefined" and not _aside(out)
    assert len((out / "records.jsonl").read_text().splitlines()) == 2  # the job + 1 cycle


# -- 3. evaluate holds its directory: two jobs cannot mix -----------------------------------
def test_3_a_second_evaluate_into_a_held_directory_is_refused(tmp_path):
    out = tmp_path / "M"
    with held_elsewhere(out) as pid:
        code, text = invoke(*EVAL, "--planner", "random", "--reps", "1", "--out", out)
    assert_one_line_error(code, text, f"pid {pid}", "in use")
    assert not (out / "records.jsonl").exists()


# -- 5. provenance cannot be rewritten ------------------------------------------------------
@pytest.mark.parametrize("change, needles", [
    (("--label", "count"), ("label 'share' there, 'count' asked",)),
    (("--plants", "toy,T1"), ("plants toy there, T1,toy asked",)),
    (("--fold", "2", "--plants", ""), ("fold None there, 2 asked",)),
])
def test_5_resume_refuses_another_run(run_copy, change, needles):
    before = (run_copy / "checkpoint.pt").read_bytes()
    args = [a for a in TRAIN if a not in ("--plants", "toy")] if "--plants" in change \
        else list(TRAIN)
    code, out = invoke(*args, *change, "--resume", "--out", run_copy)
    assert_one_line_error(code, out, "cannot be resumed as another run", *needles)
    assert (run_copy / "checkpoint.pt").read_bytes() == before


def test_5_average_refuses_snapshots_of_different_runs(tiny_run, tmp_path, toy_objs):
    other = tmp_path / "other"
    code, out = invoke(*TRAIN[:3], "--plants", toy_objs[0], *TRAIN[5:], "--out", other)
    assert code == 0, out
    code, out = invoke("average", tiny_run / "checkpoint.pt", other / "checkpoint.pt",
                       "--out", tmp_path / "swa.pt")
    assert_one_line_error(code, out, "snapshots of different runs")
    assert not (tmp_path / "swa.pt").exists()


def test_5_a_resumed_run_keeps_its_identity_and_everything_it_saw(run_copy):
    before = load_checkpoint(run_copy / "checkpoint.pt")["provenance"]
    code, out = invoke(*TRAIN[:-1], "3", "--resume", "--out", run_copy)
    assert code == 0, out
    after = load_checkpoint(run_copy / "checkpoint.pt")["provenance"]
    assert after["run"] == before["run"] and after["plants_seen"] == before["plants_seen"]
    assert json.loads((run_copy / "job.json").read_text())["job"]["plants"] == ["toy"]


# -- 8. config values are checked where they are declared --------------------------------------
@pytest.mark.parametrize("setting, needle", [
    ("iterations=-3", "SSLConfig.iterations must be at least 1, got -3"),
    ("eps_min=2", "SSLConfig.eps_min must be in [0, 1], got 2.0"),
    ("rho=1.5", "SSLConfig.rho must be in [0, 1], got 1.5"),
    ("epsilon_decay_unit=fortnight", "SSLConfig.epsilon_decay_unit must be one of"),
    ("checkpoint_every=0", "SSLConfig.checkpoint_every must be at least 1, got 0"),
    ("network.knn=0", "NetworkConfig.knn must be at least 1, got 0"),
    ("network.n_points=0", "NetworkConfig.n_points must be at least 1, got 0"),
    ("network.mlp1=", "NetworkConfig.mlp1 must hold at least one width"),
    ("batch_size=0", "SSLConfig.batch_size must be at least 1, got 0"),
])
def test_8_a_bad_setting_is_refused_naming_the_field_and_value(setting, needle, tmp_path):
    code, out = invoke(*TRAIN, "--set", setting, "--out", tmp_path / "r")
    assert_one_line_error(code, out, needle)
    assert not (tmp_path / "r").exists()


def test_8_cross_field_checks_and_python_construction():
    from sslnbv.learning.config import OfflineConfig, SSLConfig, offline_config, ssl_config

    with pytest.raises(ValueError, match=r"eps_min must be at most eps_ini \(0.2\), got 0.5"):
        ssl_config("tiny", "S2", eps_min=0.5)
    with pytest.raises(ValueError, match="OfflineConfig.epochs must be at least 1, got 0"):
        offline_config("tiny", epochs=0)
    with pytest.raises(ValueError, match=r"SSLConfig.rho must be in \[0, 1\], got 1.5"):
        SSLConfig(rho=1.5)
    with pytest.raises(ValueError, match="batch_size must be less than buffer_size"):
        ssl_config("tiny", batch_size=16)
    OfflineConfig()  # the paper's defaults pass


def test_8_a_shape_setting_that_fine_tuning_cannot_apply_is_refused(tiny_run, tmp_path):
    code, out = invoke(*TRAIN, "--init", tiny_run / "checkpoint.pt", "--set", "network.knn=8",
                       "--out", tmp_path / "r")
    assert_one_line_error(code, out, "network.knn=8 cannot apply", "knn=4")
    assert not (tmp_path / "r").exists()


# -- 10. a damaged journal is named, with what is done about it; it blocks nothing ----------
def _damage_second_line(journal):
    lines = journal.read_text().splitlines()
    record = json.loads(lines[1])
    record["recon_ratio"] = "bad"
    lines[1] = json.dumps(record)
    journal.write_text("\n".join(lines) + "\n")


@pytest.mark.slow  # three evaluations of S1 (a torn record alone: test_crossval)
def test_10_a_damaged_journal_is_named_and_its_cycles_run_again(tmp_path, caplog):
    out = tmp_path / "E"
    args = (*EVAL, "--planner", "random", "--reps", "2", "--out", out)
    code, text = invoke(*args)
    assert code == 0, text
    journal = out / "records.jsonl"
    _damage_second_line(journal)
    code, text = invoke(*args)
    assert code == 0, text
    assert str(journal) in caplog.text and "line 2 (recon_ratio is 'bad'" in caplog.text
    assert "run again" in caplog.text
    lines = journal.read_text().splitlines()
    assert len(lines) == 3 and "bad" not in journal.read_text()
    caplog.clear()
    journal.write_bytes(bytes(range(256)) * 8)  # not even text
    code, text = invoke(*args)
    assert code == 0, text
    assert str(journal) in caplog.text and "damaged" in caplog.text
    assert len(journal.read_text().splitlines()) == 3


# -- 11. a --sensor plug-in's failure is reported as the plug-in's -----------------------
DRIVERS = {
    "factory": "def make(scenario):\n    raise RuntimeError('arm not homed')\n",
    "syntax": "def make(scenario)\n    return None\n",
    "capture": ("class Arm:\n    def move_to(self, pose):\n        pass\n"
                "    def capture(self):\n        raise RuntimeError('camera unplugged')\n"
                "def make(scenario):\n    return Arm()\n"),
    "bug": ("class Arm:\n    def move_to(self, pose):\n        pass\n"
            "    def capture(self):\n        return {}['frame']\n"
            "def make(scenario):\n    return Arm()\n"),
}


@pytest.mark.parametrize("kind, needles", [
    ("factory", ("make(scenario)", "RuntimeError: arm not homed")),
    ("syntax", ("loading", "SyntaxError")),
    ("capture", ("every capture failed", "RuntimeError: camera unplugged")),
    ("bug", ("capture()", "KeyError: 'frame'")),
])
def test_11_a_sensor_plugins_failure_is_its_own(kind, needles, tmp_path):
    driver = tmp_path / f"arm_{kind}.py"
    driver.write_text(DRIVERS[kind])
    spec = f"{driver}:make"
    code, out = invoke("scan", "--plant", "mine", "--views", "0", "--sensor", spec)
    assert_one_line_error(code, out, "sensor plug-in", "arm_", *needles)
    assert "--units" not in out and "unknown plant" not in out


# -- 6. a views file's declared quaternion order is honoured, an unknown one refused -------
def test_6_a_views_files_quaternion_order_is_honoured(tmp_path):
    from sslnbv.world.scenarios import get_scenario, write_views_file

    poses = get_scenario("s1").candidates()[:6]
    xyzw = tmp_path / "xyzw.json"
    write_views_file(xyzw, poses)
    data = json.loads(xyzw.read_text())
    for view in data["views"]:
        x, y, z, w = view["quaternion"]
        view["quaternion"] = [w, x, y, z]
    data["quaternion_order"] = "wxyz"
    wxyz = tmp_path / "wxyz.json"
    wxyz.write_text(json.dumps(data))
    scan = ("scan", "--plant", "toy", "--views", "0,3", "--json", "--views-file")
    (code_a, out_a), (code_b, out_b) = invoke(*scan, xyzw), invoke(*scan, wxyz)
    assert code_a == code_b == 0, out_b
    assert json.loads(out_a.splitlines()[-1]) == json.loads(out_b.splitlines()[-1])
    data["quaternion_order"] = "zyxw"
    wxyz.write_text(json.dumps(data))
    code, out = invoke(*scan, wxyz)
    assert_one_line_error(code, out, str(wxyz), "quaternion_order 'zyxw'", "wxyz")


# -- 4. a mesh far larger than the workspace is refused before its surface is sampled -------
@pytest.mark.parametrize("scale", [1.0, 1e9])
def test_4_a_huge_mesh_is_refused_with_its_size_and_the_units_hint(scale, tmp_path):
    cylinder = trimesh.creation.cylinder(radius=0.3 * scale, height=9.6 * scale, sections=16)
    path = tmp_path / "big.obj"
    cylinder.export(path)
    code, out = invoke("scan", "--plant", path, "--views", "0", "--units", "m")
    assert_one_line_error(code, out, "plant", "measures", "units='mm'")
    assert ("9.6 m" if scale == 1 else "e+09") in out


# -- 12. messages that do not mislead -------------------------------------------------------
class _Evil:
    def __reduce__(self):
        return (print, ("this ran code from the checkpoint",))


def _write_raw_checkpoint(path, payload):
    import hashlib
    import io

    import torch

    buf = io.BytesIO()
    torch.save(payload, buf)
    body = buf.getvalue()
    path.write_bytes(b"SSLNBV-CHECKPOINT 2 sha256=%s\n" % hashlib.sha256(body).hexdigest()
                     .encode() + body)


def test_12_a_checkpoint_with_code_is_refused_without_advice_to_run_it(tmp_path):
    bad = tmp_path / "evil.pt"
    _write_raw_checkpoint(bad, {"format": 2, "model": _Evil()})
    code, out = invoke("evaluate", "--planner", "sslnbv", "--plants", "toy", "--reps", "1",
                       "--checkpoint", bad, "--out", tmp_path / "e")
    assert_one_line_error(code, out, str(bad), "could run code")
    assert "weights_only" not in out and "this ran code" not in out


def test_12_weights_of_the_wrong_shape_are_one_user_error(tiny_run, tmp_path):
    from sslnbv.learning.checkpoint import save_checkpoint

    ckpt = load_checkpoint(tiny_run / "checkpoint.pt")
    name = next(k for k, v in ckpt["model"].items() if v.ndim == 2)
    ckpt["model"][name] = ckpt["model"][name][:1]
    bad = save_checkpoint(tmp_path / "edited.pt", ckpt)
    code, out = invoke("show", "--plant", "toy", "--planner", "sslnbv", "--checkpoint", bad,
                       "--out", tmp_path / "s")
    assert_one_line_error(code, out, "weights do not fit", "size mismatch")


@pytest.mark.parametrize("args, needles, banned", [
    (("--planner", "sslnbv"), ("needs a checkpoint", "s1-fold1"), "checkpoint=PATH"),
    (("--units", "cm"), ("units must be one of m, mm", "'cm'"), "Traceback"),
])
def test_12_show_speaks_plainly(args, needles, banned, tmp_path):
    code, out = invoke("show", "--plant", "toy", *args, "--out", tmp_path / "s")
    assert_one_line_error(code, out, *needles)
    assert banned not in out


def test_12_a_full_disk_names_the_file_being_written(tmp_path, monkeypatch):
    import errno

    import sslnbv.evaluation.journal as journal

    real_open = open

    class Full:
        def __init__(self, *args, **kwargs):
            self.fh = real_open(*args, **kwargs)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")  # as write() raises it

        def writelines(self, lines):
            self.fh.writelines(lines)

    monkeypatch.setattr(journal, "open", Full, raising=False)
    out_dir = tmp_path / "E"
    code, out = invoke(*EVAL, "--planner", "random", "--reps", "1", "--out", out_dir)
    last = out.strip().splitlines()[-1]
    assert code == 2 and str(out_dir / "records.jsonl") in last and "disk is full" in last, out


# -- 9. a sweep spec is checked before any work, the file, key and value named ----------------
@pytest.mark.parametrize("text, needles", [
    ("method = []", ("method = []", "at least one value")),
    ('method = ["random"]\nreps = "ten"', ('reps = "ten"', "whole number")),
    ('method = ["random"]\nseed = []', ("seed = []", "at least one value")),
    ('method = ["random"]\nreps = 0', ("reps = 0", "at least 1")),
    ('method = ["sslnbv"]\niterations = -5', ("iterations = -5", "at least 1")),
    ('method = ["random"\nreps = 2', ("not a valid TOML file",)),
    ('method = ["random"]\npreset = ["huge"]', ("unknown preset 'huge'",)),
    ('method = ["random"]\nscenario = ["s9"]', ("unknown scenario",)),
])
def test_9_a_bad_sweep_spec_names_the_file_the_key_and_the_value(text, needles, tmp_path):
    spec = tmp_path / "grid.toml"
    spec.write_text(text + "\n")
    code, out = invoke("sweep", spec, "--out", tmp_path / "sw")
    assert_one_line_error(code, out, str(spec), *needles)
    assert not (tmp_path / "sw").exists()
