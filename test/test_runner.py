"""app/runner.py's end of a run, from one reading of every child's exit status: the plant's
end of a whole run is never taken for a child that died early, and a child that died while
the plant runs always ends the run as a failure. (The race the single reading closes, a plant
that ends between two readings, was seen once in a suite: `plant_sim exited early with status
0` after its 400 steps.)"""
from __future__ import annotations

import pytest

from neural_block_control.app.runner import run_over
from neural_block_control.loop.teardown import EXIT_TEARDOWN_HUNG

PLANT = 1   # processes: recorder, plant, controllers and references, in the run's order


@pytest.mark.parametrize(("codes", "expected"), [
    ([None, None, None], (False, None)),            # running
    ([None, 0, None], (True, None)),                # the plant ended its run: the others run on
    ([0, 0, 1], (True, None)),                      # ... whatever the others did by then
    ([None, EXIT_TEARDOWN_HUNG, None], (True, None)),   # ended its run, then the middleware hung
    ([None, 1, None], (True, PLANT)),               # the plant failed
    ([None, -9, 0], (True, PLANT)),                 # ... killed
    ([None, None, 0], (True, 2)),                   # a controller ended while the plant runs
    ([-15, None, None], (True, 0)),                 # the recorder
    ([None, None, 1, 1], (True, 2)),                # the first one named
])
def test_the_run_is_over_when_the_plant_ends_or_another_child_dies(codes, expected):
    assert run_over(codes, PLANT) == expected

