"""Planners behind one interface (:class:`~sslnbv.planners.base.Planner`), registered by name."""

from sslnbv.planners.base import Planner, make_planner, planner_names, register_planner

__all__ = ["Planner", "make_planner", "planner_names", "register_planner"]
