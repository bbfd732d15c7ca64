"""Planners behind one interface (:class:`~sslnbv.planners.base.Planner`), registered by name.

Importing the package registers this layer's planners (its modules below); the learned
ones come from :mod:`sslnbv.learning` through an entry point (see :mod:`.base`).
"""

from sslnbv.planners import oracle, simple, voxel  # noqa: F401 - registers the planners
from sslnbv.planners.base import Planner, make_planner, planner_names, register_planner

__all__ = ["Planner", "make_planner", "planner_names", "register_planner"]
