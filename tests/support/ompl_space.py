"""A user's own OMPL problem, as a new user sets it up: a 2-D ``RealVectorStateSpace`` over [-1, 1]^2 with a Python
validity function."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ompl import base as ob


def user_space(valid: Callable[[Any], bool]) -> ob.SpaceInformation:
    """The set-up ``SpaceInformation`` of [-1, 1]^2 whose validity checker is ``valid`` (a function of a state)."""
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(-1.0)
    bounds.setHigh(1.0)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(valid)
    si.setup()
    return si
