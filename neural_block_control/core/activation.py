"""The RHONN activation S(.). The paper does not specify it; design §2 fixes the logistic
1/(1+exp(-beta x)) as default with tanh(beta x) as an option."""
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
