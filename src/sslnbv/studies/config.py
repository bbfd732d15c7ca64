"""The options of the studies: light, so that the command line builds its flags from them
without loading the libraries the studies run on."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sslnbv.ray_support import Execution
from sslnbv.spec import Spec, ints, option


@dataclass(frozen=True)
class Experiment(Spec):
    """An experiment of the paper as :func:`~sslnbv.studies.experiment.run_experiment`
    runs it (``sslnbv experiment``).

    ``init`` and ``init_pcnbv`` (s2, rw): the S1 SSL-NBV and PC-NBV networks to start
    from; each one not given is trained at the budget first. ``folds`` replaces the
    budget's folds (``fast``: fold 1 only): a rerun with more folds into the same
    directory keeps the folds already done and adds the others.
    """

    name: str = option(argument=True)
    """s1, s2 or rw."""
    budget: str = "fast"
    """tiny, fast (hours on a CPU), paper."""
    seed: int = option(0, low=0)
    """Seed of the run."""
    init: Path | None = None
    """s2/rw: S1 SSL-NBV to fine-tune."""
    init_pcnbv: Path | None = None
    """s2/rw: the S1 PC-NBV."""
    force: bool = False
    """Redo every stage (default: resume)."""
    folds: tuple[int, ...] | None = option(None, parse=ints)
    """Folds instead of the budget's, e.g. 1,2,3,4,5; a rerun adds them."""
    execution: Execution = option(default_factory=Execution)
    """Where the evaluations and the folds' training runs run."""


@dataclass(frozen=True)
class DemoConfig(Spec):
    """What the demo runs; the defaults took 219 s on a quiet 2-core AMD EPYC (`make demo`
    after set-up: the planners' 100 cycles in one pool of two workers, 140 s of it)."""

    seed: int = option(0, low=0)
    """Seed of the run."""
    workers: int = option(0, low=0)
    """Worker processes (0: all cores)."""
    network: str = option("s1-fold1", cli=False)
    """The shipped network (:mod:`sslnbv.learning.pretrained`) of S1 fold ``fold``."""
    fold: int = option(1, low=1, cli=False)
    """S1 fold whose test plants the planners meet."""
    cycles: int = option(25, low=1, cli=False)
    """Paired cycles per planner (the paper: 50 per fold; fewer, to fit in 4 minutes). On
    fold 1 the shipped network leads its closest rival, Voxel-NBV, by 0.018 AUC with a
    paired SD of 0.022 (the demo at 50 cycles), which 25 cycles resolve with p of about
    4e-4."""
    baselines: tuple[str, ...] = option(("random", "predefined", "voxel"), cli=False)
    """Classic planners to beat."""
    finetune_iterations: int = option(250, low=1, cli=False)
    """Online SSL-NBV iterations on S2 (robot motions, one weak label each): 250 put the
    network ahead of its start on S2 fold 1 (+0.024 AUC, p = 3e-4 over 50 cycles,
    docs/results/adaptation.md)."""
    finetune_eval_every: int = option(250, low=1, cli=False)
    """Iterations between two points of the fine-tuning learning curve."""
    finetune_eval_cycles: int = option(20, low=1, cli=False)
    """Cycles of S2's test pepper per point of the learning curve (the same for each)."""


@dataclass(frozen=True)
class Calibration(Spec):
    """The cycles of :func:`~sslnbv.studies.calibration.calibrate_plants` (``sslnbv plants
    --calibrate``)."""

    reps: int = option(20, low=1)
    """Cycles per class (--calibrate)."""
    seed: int = option(0, low=0)
    """Seed of the run."""
    workers: int = option(0, low=0)
    """Worker processes (0: all cores)."""
