"""The settings of organ-targeted planning (ours, issue #35; docs: semantic.md), light to
import: the command line builds its options from them. The segmenters themselves are in
:mod:`sslnbv.world.segmenter`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sslnbv.spec import Spec, option
from sslnbv.world.mesh import ORGANS

UNKNOWN = -1
"""The label of a point that belongs to no known organ: background, or not detected."""
SIMULATED = "simulated"
"""The built-in segmenter's name."""
TARGETS = ORGANS
"""The organs a planner may target: those the built-in plants' triangles are labelled with."""


@dataclass(frozen=True)
class Segmentation(Spec):
    """Which segmenter labels the captures' organs for an organ-targeted label (ours,
    issue #35; docs: semantic.md). The defaults are a perfect segmentation."""

    segmenter: str = option(SIMULATED, record="summary")
    """simulated (the simulator's organ labels with the error model below), or a model:
    module:factory or file.py:factory, factory(scenario) -> an object with segment(capture)."""
    label_noise: float = option(0.0, low=0.0, high=1.0, record="summary")
    """Simulated segmenter: the share of points given another organ."""
    miss_rate: float = option(0.0, low=0.0, high=1.0, record="summary")
    """Simulated segmenter: the share of the target organ's points reported unknown."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.segmenter != SIMULATED and (self.label_noise or self.miss_rate):
            raise ValueError(f"Segmentation.label_noise and miss_rate are the simulated "
                             f"segmenter's error model; segmenter {self.segmenter} makes "
                             f"its own errors: leave them at 0, got {self.label_noise} and "
                             f"{self.miss_rate}")

    def changed(self) -> dict[str, Any]:
        """The fields that differ from their defaults."""
        default = Segmentation()
        return {k: v for k, v in vars(self).items() if getattr(default, k) != v}


