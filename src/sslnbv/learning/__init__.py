"""The learned planners: SSL-NBV (online, weakly supervised) and PC-NBV (offline).

Modules: ``config`` (hyperparameters and presets), ``network`` (the PC-NBV network),
``buffer`` (replay buffer), ``exploration`` (Eq. 1), ``losses`` (Eqs. 3-5),
``checkpoint``, ``averaging`` (SWA of a run's snapshots), ``online`` (the seven-step
loop), ``offline`` (strong supervision) and ``planner`` (registered as ``sslnbv`` and ``pcnbv``).
"""

from sslnbv.learning.config import (
    NetworkConfig,
    OfflineConfig,
    SSLConfig,
    offline_config,
    ssl_config,
)

__all__ = ["NetworkConfig", "OfflineConfig", "SSLConfig", "offline_config", "ssl_config"]
