"""`nbc tune --from-bag BAG`: the gains of an arm without a model, from a recorded excitation run
(bag/estimate.py), by the same rules as from the model (params/tuning.py): the estimated
T M^-1 of every window stands in for the model's M at the workspace's postures, so the PID's
margin is that of the coupled loop here too (docs/robots.md, "Tuning from a bag")."""
from __future__ import annotations

from pathlib import Path

from neural_block_control.app.tune import Tuned, derive
from neural_block_control.bag.estimate import bag_joints, estimate


def from_bag(bag: Path | str, robot_name: str = "the recorded arm") -> Tuned:
    joints, limits = bag_joints(bag)
    found = estimate(bag, joints)
    tuned = derive(robot_name, found.estimates([limits[j] for j in joints]), found.masses(),
                   f"bag {Path(bag).name} ({found.windows} windows)")
    for est in tuned.estimates:
        tuned.neural_comments[est.joint].append(
            f"estimated friction: viscous {est.viscous_friction:.3g} N m s/rad, Coulomb "
            f"{est.coulomb_friction:.3g} N m; {'; '.join(est.notes)}")
    return tuned
