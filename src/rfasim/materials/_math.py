"""exp and min that work on numbers, arrays and NGSolve CoefficientFunctions alike."""

from __future__ import annotations

import ngsolve as ng
import numpy as np


def exp(x):
    return ng.exp(x) if isinstance(x, ng.CoefficientFunction) else np.exp(x)


def capped(x, cap: float):
    """min(x, cap)."""
    return ng.IfPos(x - cap, cap, x) if isinstance(x, ng.CoefficientFunction) else np.minimum(x, cap)
