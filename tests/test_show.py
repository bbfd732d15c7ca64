"""`sslnbv show`: one cycle drawn on the toy plant, through the CLI."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
from PIL import Image

from test_cli import invoke, json_of

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def show(tmp_path, *args: str) -> dict:
    out = tmp_path / "show"
    code, text = invoke("show", "--plant", *args, "--out", out, "--json")
    assert code == 0, text
    result = json_of(text)
    assert json.loads((out / "show.json").read_text()) == result
    for name in result["pictures"].values():
        path = out / name
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 20_000, name
        with Image.open(path) as image:
            image.verify()
            assert min(image.size) > 300, name
    return result


def check_cycle(result: dict, n_views: int) -> None:
    views = result["views"]
    assert len(views) == n_views == len(set(views)) and views[0] == result["start_view"]
    assert all(0 <= v < 33 for v in views)
    ratio = np.asarray(result["recon_ratio"])
    assert len(ratio) == n_views and np.all(np.diff(ratio) >= 0) and ratio[-1] > ratio[0]
    assert result["ig"][0] == 1.0 and all(0 <= g <= 1 for g in result["ig"])


@pytest.mark.slow  # a second cycle drawn (the learned planner's, below, stays in make check)
def test_show_random_draws_every_picture(tmp_path):
    result = show(tmp_path, "toy", "--planner", "random", "--views", "5", "--seed", "3")
    check_cycle(result, 5)
    assert set(result["pictures"]) == {"plant", "views", "clouds", "recon_ratio"}
    assert result["predicted_ig"] == [None] * 5 and result["gain_label"] is None
    assert result["pose"]["label"] and result["points"] == sorted(result["points"])


def test_show_sslnbv_colours_candidates_by_the_ig_it_chose_from(tmp_path, toy_objs, tiny_run):
    result = show(tmp_path, toy_objs[0], "--planner", "sslnbv", "--checkpoint",
                  tiny_run / "checkpoint.pt", "--views", "3", "--seed", "1")
    check_cycle(result, 3)
    assert "gains" in result["pictures"]
    views = result["views"]
    for k, scores in enumerate(result["predicted_ig_all"]):
        assert len(scores) == 33
        free = [v for v in range(33) if v not in views[:k + 1]]
        best = max(free, key=lambda v: scores[v])
        assert views[k + 1] == best and result["predicted_ig"][k + 1] == scores[best]


@pytest.mark.skipif(importlib.util.find_spec("rerun") is not None,
                    reason="rerun-sdk is installed here")
def test_rerun_without_the_sdk_says_what_to_install(tmp_path):
    code, out = invoke("show", "--plant", "toy", "--out", tmp_path / "show", "--rerun",
                       tmp_path / "cycle.rrd")
    assert code == 2 and "pip install 'sslnbv[viz]'" in out and "Traceback" not in out
    assert not (tmp_path / "show").exists()  # refused before any work


def test_rerun_records_the_cycle(tmp_path):
    pytest.importorskip("rerun")
    code, out = invoke("show", "--plant", "toy", "--planner", "voxel", "--views", "3",
                       "--out", tmp_path / "show", "--rerun", tmp_path / "cycle.rrd")
    assert code == 0, out
    assert (tmp_path / "cycle.rrd").stat().st_size > 10_000


@pytest.mark.parametrize("args, message", [
    (("--views", "0"), "--views must be between 1 and 33"),
    (("--checkpoint", "x.pt"), "takes no checkpoint"),
    (("--planner", "nope"), "unknown planner"),
])
def test_show_bad_input_gives_one_clear_error(tmp_path, args, message):
    code, out = invoke("show", "--plant", "toy", "--out", tmp_path / "show", *args)
    assert code == 2 and message in out and "Traceback" not in out
