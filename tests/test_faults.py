"""Faults in the loop: captures that raise, return nothing or NaN / inf are logged,
counted, and the cycle goes on."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from sslnbv.env.cycle import ReconstructionCycle
from sslnbv.env.factory import CycleFactory
from sslnbv.learning.checkpoint import load_checkpoint
from sslnbv.learning.config import ssl_config
from sslnbv.learning.online import train_sslnbv
from sslnbv.world.sources import ViewSource

KINDS = ("raise", "nothing", "nan")


class FaultySource:
    """A :class:`ViewSource` wrapper that spoils every ``every``-th capture, in turn by
    raising, returning None and returning a cloud with NaN and inf points."""

    def __init__(self, source: ViewSource, log: dict[str, int], every: int = 20) -> None:
        self.source, self.log, self.every = source, log, every
        self.candidates, self.camera = source.candidates, source.camera
        self.delta_m = source.delta_m

    def __getattr__(self, name: str):  # workspace, grid and the rest of the wrapped source
        return getattr(self.source, name)

    def capture(self, view: int):
        self.log["captures"] += 1
        cloud = self.source.capture(view)
        if self.log["captures"] % self.every:
            return cloud
        kind = KINDS[self.log["faults"] % len(KINDS)]
        self.log["faults"] += 1
        if kind == "raise":
            raise RuntimeError("sensor timeout")
        if kind == "nothing":
            return None
        bad = cloud.copy()
        bad[::3] = np.nan
        bad[1::7] = np.inf
        return bad

    def ground_truth(self):
        return self.source.ground_truth()


def test_each_kind_of_fault_is_counted_and_the_cycle_goes_on(make_cycle, caplog):
    log = {"captures": 0, "faults": 0}
    base = make_cycle(0)
    cycle = ReconstructionCycle(FaultySource(base.source, log, every=2), 10)
    state = cycle.reset(0)
    for view in (3, 6, 9, 12, 15):
        state = cycle.step(view)
    assert cycle.faults == log["faults"] == 3
    assert caplog.text.count("capture fault") == 3
    assert np.isfinite(state.accumulated).all() and len(state.accumulated) > 0
    assert all(0 <= g <= 1 for g in state.ig) and np.all(np.diff(state.recon_ratio) >= 0)


def test_a_bad_shape_is_a_fault(make_cycle):
    base = make_cycle(0)

    class Flat:
        candidates, camera, delta_m = base.candidates, base.camera, base.delta_m
        workspace_bounds_m, grid_shape = base.workspace_bounds_m, base.grid_shape

        def capture(self, view):
            return np.zeros((5, 2))

        def ground_truth(self):
            return base.ground_truth

    cycle = ReconstructionCycle(Flat(), 10)
    assert cycle.reset(0).ig == [0.0] and cycle.faults == 1


@pytest.mark.slow  # trains 100 iterations: a rate over a hundred captures
def test_a_tiny_run_with_5_percent_capture_faults_finishes_and_counts_them(tmp_path,
                                                                           small_s1):
    factory = CycleFactory(small_s1, ("toy",))
    log = {"captures": 0, "faults": 0}

    def faulty(rng: np.random.Generator) -> ReconstructionCycle:
        source = factory.source("toy", small_s1.sample_placement(rng), rng)
        return ReconstructionCycle(FaultySource(source, log), small_s1.n_views)

    cfg = ssl_config("tiny", iterations=100)
    path = train_sslnbv(cfg, faulty, tmp_path, rng_seed=0, device=torch.device("cpu"))
    with open(tmp_path / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    counted = sum(int(r["faults"]) for r in rows)
    print(f"\nfault injection: {log['captures']} captures, {log['faults']} injected "
          f"({100 * log['faults'] / log['captures']:.1f} %), {counted} counted in "
          f"metrics.csv over {len(rows)} iterations; final loss {rows[-1]['loss']}")
    assert load_checkpoint(path)["iteration"] == len(rows) == 100
    assert log["faults"] >= 5 and counted == log["faults"]
    assert log["faults"] / log["captures"] == pytest.approx(0.05, abs=0.01)
    losses = [float(r["loss"]) for r in rows if r["loss"]]
    assert losses and np.isfinite(losses).all()
