"""sslnbv: self-supervised next-best-view planning for 3D plant reconstruction.

An implementation of SSL-NBV (Ci et al.) with its baselines and experiments.
Layers, each importing only those below it::

    geometry -> world -> env -> planners -> learning -> evaluation -> cli
"""

__version__ = "0.1.0"
