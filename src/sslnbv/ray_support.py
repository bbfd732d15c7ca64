"""Ray, the optional engine of ``--backend ray`` (``pip install -e '.[ray]'``).

Nothing imports Ray but the Ray backends (:mod:`sslnbv.evaluation.ray_backend`,
:mod:`sslnbv.learning.actors`' Ray actors), and they get it from :func:`import_ray` when
they run: the core runs without it, and ``--backend ray`` without Ray installed fails in
one line saying what to install.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sslnbv.spec import Spec, option

INSTALL_HINT = "pip install -e '.[ray]' (or pip install 'sslnbv[ray]')"
BACKENDS = ("local", "ray")
"""``--backend``: this machine's process pool, or Ray tasks on a Ray cluster."""


def import_ray() -> Any:
    """The ``ray`` module, or a clear error saying how to install it (a ValueError, as
    for the package's other optional dependencies: the CLI's one-line user error)."""
    try:
        import ray
    except ImportError:
        raise ValueError(f"the ray backend needs Ray, which is not installed: "
                          f"{INSTALL_HINT}") from None
    return ray


def init_ray(address: str | None = None) -> Any:
    """Ray, connected: to the instance this process already joined, else to ``address``
    (a cluster's ``HOST:PORT``, or ``auto`` for the one ``ray start`` runs here), else
    to ``RAY_ADDRESS`` or a new local instance on this machine's cores."""
    import os

    ray = import_ray()
    if not ray.is_initialized():
        joining = address is not None or "RAY_ADDRESS" in os.environ
        own = {} if joining else {"include_dashboard": False}  # a cluster keeps its own
        ray.init(address=address, log_to_driver=False, configure_logging=False, **own)
    return ray


def check_backend(name: str) -> None:
    """Fail before any work on an unknown backend, or on ``ray`` where it is missing."""
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    if name == "ray":
        import_ray()


@dataclass(frozen=True)
class Execution(Spec):
    """Where the work runs: worker processes here, or Ray on a cluster. The results are the
    same either way; only the order in which cycles finish differs."""

    backend: str = option("local", choices=BACKENDS)
    """Where it runs: local (worker processes here) or ray (Ray tasks and actors; pip
    install -e '.[ray]')."""
    workers: int = option(0, low=0)
    """Worker processes of the local backend (0: all cores)."""
    ray_address: str | None = None
    """The Ray cluster to join, HOST:PORT or auto (the one `ray start` runs here); default
    RAY_ADDRESS, else a new local instance."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_backend(self.backend)
