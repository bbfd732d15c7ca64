"""The demo end to end on a small budget: the shipped network, a baseline, the S2
fine-tuning curve and the pictures, all in report.md."""

from __future__ import annotations

import json

import pytest

from sslnbv.studies.demo import DemoConfig, run_demo

pytestmark = pytest.mark.slow  # starts Ray / ROS, trains or runs a study: make check skips it

def test_demo_writes_its_report(tmp_path):
    cfg = DemoConfig(workers=1, cycles=2, baselines=("random",), finetune_iterations=4,
                     finetune_eval_every=2, finetune_eval_cycles=1)
    report = run_demo(tmp_path, cfg).read_text()
    for png in ("recon_ratio.png", "finetune_s2.png"):
        assert f"]({png})" in report and (tmp_path / png).stat().st_size > 10_000
    data = json.loads((tmp_path / "demo.json").read_text())
    assert [i for i, _, _ in data["finetune_curve"]] == [0, 2, 4]
    gain = data["finetune_gain"]  # the last copy against the start, on the same cycle
    assert gain["n"] == 1 and abs(gain["d_auc"] - (data["finetune_curve"][-1][1]
                                                  - data["finetune_curve"][0][1])) < 1e-9
    assert "**Committed, the long run**" in report and "0.891 after 0" in report
    assert set(data["comparison"]["paired"]) == {"random"}
    assert data["pictures"] and all((tmp_path / p).is_file() for p in data["pictures"])
    assert "| SSL-NBV (shipped) |" in report and "p (paired t-test)" in report
