"""What the seeded random walks of the robustness tests feed a layer (test_safety's safety layer,
test_guards' joint controller): values as a broken sensor, a garbled message or a wrong
parameter would give them."""
from __future__ import annotations

import math
import random


def hostile_value(rng: random.Random, scale: float) -> float:
    """A measurement or command: mostly ordinary (uniform in +-scale), sometimes huge (+-1e6,
    +-1e300), NaN or infinite."""
    r = rng.random()
    if r < 0.04:
        return math.nan
    if r < 0.06:
        return rng.choice((math.inf, -math.inf))
    if r < 0.10:
        return rng.choice((1e300, -1e300, 1e6, -1e6))
    return rng.uniform(-scale, scale)
