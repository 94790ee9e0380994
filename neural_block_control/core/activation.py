"""The RHONN activation S(.). The paper does not give it: the logistic 1/(1+exp(-beta x)) and
tanh(beta x) are offered; the shipped gains use tanh with a small beta, since with (18)'s
regressors, which have no bias term, the logistic's S(0) = 1/2 makes the loop chatter
(docs/method.md, "The identifier")."""
from __future__ import annotations

import math
from typing import Callable

ACTIVATIONS = ("logistic", "tanh")


def make_activation(kind: str, beta: float) -> Callable[[float], float]:
    """Return S(x) for `kind` with slope `beta` (> 0); scalar floats, for speed in the loop."""
    if kind not in ACTIVATIONS:
        raise ValueError(f"activation: {kind!r} is not one of {', '.join(ACTIVATIONS)}")
    if not (math.isfinite(beta) and beta > 0.0):
        raise ValueError(f"beta: {beta!r} must be a finite number > 0")
    if kind == "tanh":
        return lambda x: math.tanh(beta * x)

    def logistic(x: float) -> float:
        z = -beta * x
        if z > 700.0:  # exp overflows past ~709; the limit is 0
            return 0.0
        return 1.0 / (1.0 + math.exp(z))

    return logistic
