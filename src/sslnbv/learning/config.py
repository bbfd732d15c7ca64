"""Hyperparameters of the learned planners: one dataclass each, paper values as defaults.

Presets and scenarios are *named overrides* applied on top of the paper defaults, never
copies of them::

    cfg = ssl_config("fast", scenario="S2", iterations=500)

Nested dataclass fields (``SSLConfig.network``) take a nested ``dict`` of overrides.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from sslnbv.ray_support import Execution
from sslnbv.spec import Spec, check_fields, items, option, organ_weights
from sslnbv.world.semantics import TARGETS, Segmentation

C = TypeVar("C")

PRECISIONS = ("fp32", "bf16", "auto")
"""The arithmetic a network may train and predict in (:attr:`NetworkConfig.precision`)."""


@dataclass(frozen=True)
class NetworkConfig(Spec):
    """The PC-NBV network (Zeng et al. 2020) as used by SSL-NBV, paper section 2.1.2.

    Widths not stated in the SSL-NBV paper come from the PC-NBV / PU-GAN design (see
    ``docs/references.md``, "PC-NBV network").
    """

    n_points: int = option(512, low=1)
    """Points sampled from the accumulated cloud P^a_t per forward pass (section 2.2.3)."""
    knn: int = option(16, low=1)
    """k nearest neighbours (feature space, self excluded) of each dense EdgeConv block."""
    growth: int = option(12, low=1)
    """Growth rate: channels added by each layer of a dense EdgeConv block."""
    dense_layers: int = option(3, low=1)
    """Layers per dense EdgeConv block."""
    n_blocks: int = option(4, low=1)
    """Dense EdgeConv blocks; per-point channels 84 -> 144 -> 204 -> 264 with the defaults."""
    prep_channels: int = option(24, low=1)
    """Width of the first 1x1 conv and of the 1x1 "prep" conv before blocks 2..n (2*growth)."""
    mlp1: tuple[int, ...] = option((1024, 1024), low=1)
    """MLP1: per-point 1x1 conv widths after self-attention, then max-pool to G1."""
    mlp2: tuple[int, ...] = option((1024, 512, 256), low=1)
    """MLP2: fully connected hidden widths; a last layer of width M is appended."""
    batchnorm: bool = True
    """BatchNorm before each hidden ReLU, as in the public PyTorch port of PC-NBV."""
    precision: str = option("fp32", choices=PRECISIONS)
    """Arithmetic of training and prediction alike: ``fp32`` (the paper's), ``bf16``
    (autocast: matrix products in bfloat16, weights, BatchNorm statistics and the loss in
    fp32; on the CPU the dense EdgeConv blocks run in fp32 fused kernels, being
    memory-bound, :mod:`sslnbv.learning.edgeconv_kernels`) or ``auto`` (bf16 where the
    CPU has AMX or AVX512-BF16, or on a CUDA GPU with bf16 support; else fp32)."""
    input_organs: tuple[str, ...] = ()
    """Ours (issue #35): organs whose segmenter labels enter the network beside each
    point's x, y, z, one channel each: 1 where the cycle's segmenter labelled the point
    that organ, 0 for every other organ and for unknown points (e.g. ``("fruit",)``).
    () is PC-NBV's input, the coordinates only. The first layer then takes 3 +
    len(input_organs) channels (:mod:`sslnbv.learning.network`)."""

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.mlp1:
            raise ValueError("NetworkConfig.mlp1 must hold at least one width, got ()")
        unknown = [o for o in self.input_organs if o not in TARGETS]
        if unknown or len(set(self.input_organs)) != len(self.input_organs):
            raise ValueError(f"NetworkConfig.input_organs must name distinct organs of "
                             f"{', '.join(TARGETS)}, got {self.input_organs!r}")
        if self.knn >= self.n_points:
            raise ValueError(f"NetworkConfig.knn must be less than n_points "
                             f"({self.n_points}): each point's neighbours exclude itself, "
                             f"got {self.knn}")

    @property
    def in_channels(self) -> int:
        """Channels of each input point: x, y, z and one per :attr:`input_organs`."""
        return 3 + len(self.input_organs)


@dataclass(frozen=True)
class SSLConfig(Spec):
    """Online self-supervised training of SSL-NBV, paper sections 2.1.1, 2.1.4 and 2.2.3.

    Defaults are experiment S1. Not in the paper, taken from the authors' later code:
    ``lr``, ``weight_decay`` and the optional StepLR (``lr_step_updates``, ``lr_gamma``).

    Reading of Eq. 1: step 2 says epsilon is "decayed by a decay rate rho every
    iteration", and an iteration is one pass of the seven steps (one robot motion), so
    ``t`` is the global iteration counter, t = 1 at the first iteration of training. With
    rho = 0.95 epsilon reaches eps_min = 0.2 after 32 iterations, i.e. about when the
    buffer first holds more than N samples. ``epsilon_decay_unit = "cycle"`` is the
    alternative reading (t counts reconstruction cycles), offered as an option.

    Reading of a cycle: ``views_per_cycle`` (n) counts every view of a cycle including
    the random start view, which is captured by ``cycle.reset`` and is not an iteration
    (there is no prediction to supervise before the first capture). A cycle therefore
    has n - 1 iterations, and each iteration is one robot motion used for training, so
    one annotation of A_ssl (section 2.3.2).
    """

    network: NetworkConfig = field(default_factory=NetworkConfig)
    """The DL-NBV network."""
    label: str = "share"
    """The measured IG the network learns (step 4): ``share`` is Eq. 2, the paper's; any
    label of :data:`sslnbv.geometry.metrics.LABELS` (``count``, ``log_count``, ``roi``...)."""
    target: str | None = option(None, choices=TARGETS)
    """Ours (issue #35): the organ a target label counts (``roi``, SSL-Semantic-NBV's),
    and whose R the evaluation reports beside the whole plant's; None: the paper's whole
    plant."""
    organ_weights: dict[str, float] | None = None
    """Ours: weight of each organ's points in the label (others 1), by the segmenter's
    labels: ``count`` weighted by organ; None: every point counts 1."""
    hindsight: bool = False
    """Ours, not the paper's: each capture also labels the samples of the cycle's earlier
    states, with its label against P^a as it was then (:meth:`ReconstructionCycle.
    earlier_labels`). The robot's own data only, no extra motion: A_ssl is unchanged,
    but a sample gathers the labels of every view taken after it."""
    iterations: int = option(50_000, low=1)
    """T: training iterations (robot motions), section 2.2.3 / 4.3.3."""
    augment_symmetry: bool = False
    """Ours, not the paper's: turn each replayed sample with the world about the axis of a
    full-cylinder candidate set (:mod:`sslnbv.learning.augment`); labels stay exact."""
    views_per_cycle: int = option(10, low=1)
    """n: views per reconstruction cycle, start view included (section 2.2)."""
    buffer_size: int = option(1000, low=1)
    """l: capacity of the circular replay buffer D (section 2.2.3)."""
    batch_size: int = option(32, low=1)
    """N: batch size; training starts once len(D) > N (step 7)."""
    updates_per_iteration: int = option(1, low=1)
    """Ours, not the paper's (its step 7 makes one): Adam updates per robot motion, each
    on its own random batch (Stable-Baselines3's ``gradient_steps``). More updates spend
    compute, not annotations: A_ssl stays one per motion."""
    eps_ini: float = option(1.0, low=0, high=1)
    """epsilon_ini of Eq. 1."""
    eps_min: float = option(0.2, low=0, high=1)
    """epsilon_min of Eq. 1."""
    rho: float = option(0.95, low=0, high=1)
    """Decay rate rho of Eq. 1."""
    epsilon_decay_unit: str = option("iteration", choices=("iteration", "cycle"))
    """What t of Eq. 1 counts: "iteration" (paper, step 2) or "cycle" (option)."""
    lr: float = option(1e-3, low=0)
    """Adam learning rate (authors' later code; the paper does not state it)."""
    weight_decay: float = option(1e-6, low=0)
    """Adam weight decay (authors' later code)."""
    lr_step_updates: int = option(0, low=0)
    """StepLR period in optimiser updates; 0 = constant lr. Authors' later code: 200."""
    lr_gamma: float = option(0.95, low=0)
    """StepLR factor (authors' later code), used only when lr_step_updates > 0."""
    eval_every: int = option(1000, low=0)
    """K: score the planner on the validation cycles every K iterations; 0 = never."""
    eval_cycles: int = option(10, low=1)
    """Validation cycles (fixed seed, training-distribution plants) per evaluation."""
    checkpoint_every: int = option(1000, low=1)
    """Iterations between checkpoints (one is always written at the end)."""
    snapshot_at: tuple[int, ...] = option((), low=1)
    """Iterations after which a copy of the checkpoint is kept as
    ``checkpoint-<iteration>.pt``: the networks of the annotation-efficiency curves
    (Figs. 8 and 11), taken at fixed ratios A_ssl / A_off. Those beyond T are never
    reached."""
    overlap: bool = option(False)
    """Ours, not the paper's: collection beside learning. The Adam update(s) of iteration t
    run on a worker thread while iteration t + 1's steps 1-6 (prediction, choice, capture,
    Eq. 2, fusion) run on the main one, so the network that acts is one update stale (it
    has all updates up to t - 1). False is the paper's sequential loop
    (:func:`~sslnbv.learning.online.train_sslnbv`)."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.eps_min > self.eps_ini:
            raise ValueError(f"SSLConfig.eps_min must be at most eps_ini ({self.eps_ini}), "
                             f"got {self.eps_min}")
        if self.batch_size >= self.buffer_size:  # step 7 trains once len(D) > N
            raise ValueError(f"SSLConfig.batch_size must be less than buffer_size "
                             f"({self.buffer_size}): training starts once the buffer holds "
                             f"more than a batch, got {self.batch_size}")


@dataclass(frozen=True)
class OfflineConfig(Spec):
    """Offline strongly supervised PC-NBV training, paper sections 2.1.4 and 2.2.4.

    Every sample carries the true label of all M candidates (A_off = F x M, section
    2.3.2): by default the ground-truth coverage gain PC-NBV was designed for. Batch size
    and network are SSL-NBV's; 200 epochs of F / N = 250 batches is 50,000 updates,
    matching SSL-NBV's T as section 2.2.4 asks ("similar ... training iterations and
    epochs"). Samples are states of cycles driven by random views.
    """

    network: NetworkConfig = field(default_factory=NetworkConfig)
    """The DL-NBV network (same as SSL-NBV)."""
    label: str = "coverage"
    """PC-NBV's strong label: ``coverage``, the share of the ground-truth surface P^o a
    view adds (Zeng et al.; it needs complete plant models), or a self-supervised label
    of :data:`sslnbv.geometry.metrics.LABELS` (``share`` is Eq. 2)."""
    target: str | None = option(None, choices=TARGETS)
    """Ours: the organ a target label counts (as :attr:`SSLConfig.target`)."""
    organ_weights: dict[str, float] | None = None
    """Ours: weight of each organ's points in the label (as :attr:`SSLConfig.organ_weights`)."""
    n_samples: int = option(8000, low=1)
    """F: training samples, each labelled for all M views (S1: 8000, RW: 1920)."""
    views_per_cycle: int = option(10, low=1)
    """n: views per collection cycle, start view included; n - 1 samples per cycle."""
    epochs: int = option(200, low=1)
    """Passes over the F samples."""
    batch_size: int = option(32, low=1)
    """N: batch size (same as SSL-NBV)."""
    lr: float = option(1e-3, low=0)
    """Adam learning rate (PyTorch port of PC-NBV)."""
    weight_decay: float = option(1e-6, low=0)
    """Adam weight decay (PyTorch port of PC-NBV)."""
    lr_step_epochs: int = option(0, low=0)
    """StepLR period in epochs; 0 = constant lr. PyTorch port of PC-NBV: 20."""
    lr_gamma: float = option(0.7, low=0)
    """StepLR factor (PyTorch port of PC-NBV), used only when lr_step_epochs > 0."""
    eval_every: int = option(10, low=0)
    """Score the planner on the validation cycles every this many epochs; 0 = never."""
    eval_cycles: int = option(10, low=1)
    """Validation cycles (fixed seed, training-distribution plants) per evaluation."""
    checkpoint_every: int = option(500, low=1)
    """During collection, checkpoint at the first cycle end after every this many samples
    (then after every epoch)."""


@dataclass(frozen=True)
class ActorConfig(Spec):
    """How many robots feed the learner, and how often they get its weights."""

    actors: int = option(1, low=0)
    """k robots, each with its own simulated plant and copy of the weights, feeding one
    learner (0: the sequential loop; 1 is the same run through the actor machinery)."""
    sync_every: int = option(1, low=1)
    """Rounds (one motion of every actor) between refreshes of the actors' weights."""
    execution: Execution = option(default_factory=Execution)
    """local: the actors take turns in this process; ray: one Ray actor each, in
    parallel (:mod:`sslnbv.ray_support`)."""


METHODS = ("sslnbv", "pcnbv")
"""The trainers: online self-supervised SSL-NBV, offline strongly supervised PC-NBV."""


@dataclass(frozen=True)
class TrainSpec(Spec):
    """A training run of ``sslnbv train`` besides its scenario and directory (the configs'
    own fields are ``settings``: :class:`~sslnbv.learning.config.SSLConfig`,
    :class:`~sslnbv.learning.config.OfflineConfig`)."""

    method: str = option("sslnbv", choices=METHODS)
    """sslnbv (online, weakly supervised) or pcnbv (offline, strongly supervised)."""
    fold: int = option(1, low=1)
    """Cross-validation fold: its test plants are never seen."""
    iterations: int | None = option(None, low=1)
    """T: iterations (sslnbv) or optimisation steps (pcnbv); default: the paper's."""
    preset: str = option("paper", choices=("paper", "fast", "tiny"))
    """paper, fast (CPU) or tiny (tests)."""
    init: Path | None = None
    """Start from this checkpoint (fine-tuning): a path or a shipped network's name."""
    resume: bool = False
    """Continue the run in the directory where it stopped."""
    overwrite: bool = False
    """Replace the run already in the directory (set aside until the new one has run)."""
    seed: int = option(0, low=0)
    """Seed of the run."""
    plants: tuple[str, ...] | None = option(None, parse=items)
    """Training plants instead of the fold's (ids or mesh files); the run has no fold."""
    dataset: Path | None = None
    """Train on a pre-collected dataset."""
    samples: int | None = option(None, low=1)
    """pcnbv: F, the offline training samples."""
    units: str | None = None
    """m or mm, where a mesh file does not say."""
    label: str | None = None
    """IG label: share (Eq. 2, the paper's), count, log_count, growth, roi (the target
    organ's new points, SSL-Semantic-NBV's; needs target); pcnbv also coverage (ground
    truth, its default). Default: init's, else the method's."""
    target: str | None = option(None, choices=TARGETS)
    """The organ the roi label counts and evaluate reports R of, e.g. fruit (docs:
    semantic.md). Default: init's, else none (the whole plant, the paper's)."""
    organ_weights: dict[str, float] | None = option(None, parse=organ_weights)
    """Weight captured points by organ in the IG label, by the segmenter's labels, e.g.
    fruit=5 (others 1). Default: init's."""
    segmentation: Segmentation = option(default_factory=Segmentation)
    """Which segmenter labels the captures' organs."""
    input_organs: tuple[str, ...] | None = option(None, parse=items)
    """Organs whose segmenter labels the network reads beside each point's x, y, z, one
    0/1 channel each, e.g. fruit (docs: semantic.md); an xyz-only init is widened with
    zero weights for them. Default: init's, else none (PC-NBV's xyz input)."""
    precision: str | None = option(None, choices=("fp32", "bf16", "auto"))
    """fp32, bf16 or auto (bf16 where the hardware has it). Default: the preset's."""
    sensor: str | None = None
    """A robot instead of the simulator: module:factory or file.py:factory."""
    settings: tuple[str, ...] = option((), flag="set", multiple=True)
    """KEY=VALUE: any field of the method's config (SSLConfig / OfflineConfig), e.g. --set
    rho=0.9 --set network.knn=8; applied last, recorded in the checkpoint."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.resume and self.overwrite:
            raise ValueError("resume continues the run in the directory, overwrite replaces "
                             "it: choose one")


_FAST_NET = {"n_points": 256, "knn": 8, "growth": 8, "prep_channels": 16, "mlp1": (256, 256),
             "mlp2": (256, 128, 64), "precision": "auto"}
_TINY_NET = {"n_points": 32, "knn": 4, "growth": 4, "dense_layers": 2, "n_blocks": 2,
             "prep_channels": 8, "mlp1": (32, 32), "mlp2": (32, 16)}

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "ssl": {
        "paper": {},
        "fast": {"network": _FAST_NET, "iterations": 5000, "eval_every": 500,
                 "checkpoint_every": 500},
        "tiny": {"network": _TINY_NET, "iterations": 24, "views_per_cycle": 4,
                 "buffer_size": 16, "batch_size": 4, "eval_every": 0, "eval_cycles": 2,
                 "checkpoint_every": 6},
    },
    "offline": {
        "paper": {},
        "fast": {"network": _FAST_NET, "n_samples": 800, "epochs": 20, "eval_every": 5},
        "tiny": {"network": _TINY_NET, "n_samples": 12, "views_per_cycle": 4, "epochs": 2,
                 "batch_size": 4, "eval_every": 0, "eval_cycles": 2, "checkpoint_every": 6},
    },
}
"""Named overrides per config kind: ``paper`` (the defaults), ``fast`` (CPU runs; bf16
where the hardware has it) and ``tiny`` (tests; trains in seconds)."""

SCENARIOS: dict[str, dict[str, dict[str, Any]]] = {
    "ssl": {
        "S1": {},
        "S2": {"eps_ini": 0.2, "iterations": 12_400},
        "RW": {"eps_ini": 1.0, "iterations": 25_000, "views_per_cycle": 15},
    },
    "offline": {
        "S1": {},
        "S2": {},
        "RW": {"n_samples": 1920, "views_per_cycle": 15},
    },
}
"""Named overrides per experiment (section 2.2.3), applied before the preset."""


def apply_overrides(cfg: C, overrides: dict[str, Any]) -> C:
    """A copy of dataclass ``cfg`` with ``overrides``; a dict value recurses into a field.

    Raises
    ------
    ValueError
        If a key is not a field of ``cfg``.
    """
    names = {f.name for f in dataclasses.fields(cfg)}  # type: ignore[arg-type]
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(f"{type(cfg).__name__} has no field(s) {sorted(unknown)}; "
                         f"valid: {sorted(names)}")
    changes = {}
    for key, value in overrides.items():
        current = getattr(cfg, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(current):
            value = apply_overrides(current, value)
        elif isinstance(value, list):
            value = tuple(value)
        changes[key] = value
    return dataclasses.replace(cfg, **changes)  # type: ignore[type-var]


def _make(kind: str, base: C, preset: str, scenario: str | None, extra: dict[str, Any]) -> C:
    if preset not in PRESETS[kind]:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS[kind])}")
    cfg = base
    if scenario is not None:
        if scenario not in SCENARIOS[kind]:
            raise ValueError(f"unknown scenario {scenario!r}; "
                             f"choose one of {sorted(SCENARIOS[kind])}")
        cfg = apply_overrides(cfg, SCENARIOS[kind][scenario])
    # The preset comes after the scenario: a budget's sizes (T, F, n) win over the
    # paper's per-experiment ones, so `tiny` stays tiny on S2 and RW.
    return apply_overrides(apply_overrides(cfg, PRESETS[kind][preset]), extra)


def ssl_config(preset: str = "paper", scenario: str | None = None, **overrides: Any) -> SSLConfig:
    """The SSL-NBV config: paper defaults, then ``scenario``, ``preset``, ``overrides``."""
    return _make("ssl", SSLConfig(), preset, scenario, overrides)


def offline_config(
    preset: str = "paper", scenario: str | None = None, **overrides: Any
) -> OfflineConfig:
    """The PC-NBV offline config: paper defaults, then ``scenario``, ``preset``, overrides."""
    return _make("offline", OfflineConfig(), preset, scenario, overrides)


def parse_settings(cls: type, settings: Sequence[str]) -> dict[str, Any]:
    """Overrides of dataclass ``cls`` from ``KEY=VALUE`` strings (``sslnbv train --set``):
    ``rho=0.9``, ``network.knn=8`` (a field of a nested config), ``network.mlp1=256,256``
    (a tuple). Each value is parsed to its field's type.

    Raises
    ------
    ValueError
        On a setting without ``=``, a key that is not a field (naming the valid ones) or a
        value that does not parse.
    """
    overrides: dict[str, Any] = {}
    for setting in settings:
        key, sep, text = setting.partition("=")
        if not sep:
            raise ValueError(f"setting {setting!r}: expected KEY=VALUE, e.g. rho=0.9")
        *path, name = key.strip().split(".")
        target, owner = overrides, cls
        for part in path:
            owner = _field_type(owner, part, key)
            if not dataclasses.is_dataclass(owner):
                raise ValueError(f"setting {key}: {part} is not a nested config")
            target = target.setdefault(part, {})
        target[name] = _parse_value(_field_type(owner, name, key), text.strip(), key)
    return overrides


def _field_type(cls: type, name: str, key: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    if name not in names:
        raise ValueError(f"setting {key}: {cls.__name__} has no field {name!r}; valid: "
                         f"{', '.join(names)}")
    return hints[name]


def _parse_value(kind: Any, text: str, key: str) -> Any:
    """``text`` as a value of type ``kind`` (bool, int, float, str or tuple[T, ...])."""
    try:
        if typing.get_origin(kind) is tuple:
            item = typing.get_args(kind)[0]
            return tuple(_parse_value(item, t.strip(), key) for t in text.split(",") if t)
        if kind is bool:
            return {"true": True, "1": True, "yes": True,
                    "false": False, "0": False, "no": False}[text.lower()]
        if kind in (int, float, str):
            return kind(text)
    except (KeyError, ValueError):
        raise ValueError(f"setting {key}={text}: not a {_type_name(kind)}") from None
    raise ValueError(f"setting {key}: a {_type_name(kind)} cannot be set from the command line")


def _type_name(kind: Any) -> str:
    return getattr(kind, "__name__", str(kind))


def config_from_dict(cls: type[C], data: dict[str, Any]) -> C:
    """Rebuild a config saved with ``dataclasses.asdict`` (tuples restored, nested ok)."""
    return apply_overrides(cls(), data)
