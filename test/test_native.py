"""The compiled sub-step (sim_plant/native.py): built by `make setup`, used by every N-joint
tanh plant, equal to the Python path it replaces, and refused where it would not be."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from neural_block_control.params import files as cfg
from sim_plant import native, native_build
from sim_plant.generic import Integrator
from sim_plant.model import ArmModel
from sim_plant.plant import ArmPlant
from sim_plant.robot import load_robot

ROOT = Path(__file__).resolve().parents[1]
T = 0.0025


def robot(name: str):
    return load_robot(cfg.for_node(cfg.read_parameter_file(ROOT / "config" / "robots" / f"{name}.yaml"),
                                   "plant_sim"))


@pytest.fixture(scope="module")
def ur5():
    return robot("ur5")


def test_the_compiled_sub_step_is_built_and_used(ur5) -> None:
    """`make setup` builds it (tools/build_native.py); a plant that silently fell back to
    Python would run the 6-joint arm at half the speed the README gives."""
    if os.environ.get(native.SWITCH_VARIABLE) == "0":
        pytest.skip(f"{native.SWITCH_VARIABLE}=0 asks for the Python path")
    assert native.unavailable() == ""
    plant = ArmPlant(ur5, sample_time=T)
    assert plant.compiled and plant.integration == "compiled sub-step"


@pytest.mark.parametrize("name", ["ur5", "panda", "double_pendulum"])
def test_the_compiled_plant_equals_the_python_plant(name: str) -> None:
    """One second with a torque that moves every joint, whole samples and samples whose
    torque switches off the sub-step grid (the realtime path): the same trajectory to
    rounding (Eigen's and numpy's M a sum in different orders)."""
    arm = robot(name)
    # (a 2-joint arm takes the float path unless told otherwise)
    compiled = ArmPlant(arm, sample_time=T, fast_path=False)
    python = ArmPlant(arm, sample_time=T, fast_path=False, compiled=False)
    assert compiled.compiled and not python.compiled
    assert python.integration == "Python: compiled=False"
    q0 = np.array(arm.home_positions)
    compiled.reset(q0)
    python.reset(q0)
    limits = np.array([j.effort_limit for j in arm.joints])
    model = ArmModel.from_robot(arm)
    worst = speed = 0.0
    for k in range(400):
        # gravity held and a small swing on top: the open-loop arm must not run away, or rounding
        # would grow as it does in any chaotic trajectory
        tau = model.gravity(python.q) + 0.05 * limits * np.sin(0.02 * k + np.arange(arm.n))
        if k % 5 == 2:
            segments = [(0.0, tau), (0.9e-3, 0.3 * tau)]
            np.testing.assert_allclose(compiled.step_piecewise(segments), python.step_piecewise(segments),
                                       rtol=0, atol=1e-12)
        else:
            np.testing.assert_array_equal(compiled.step(tau), python.step(tau))
        worst = max(worst, float(np.max(np.abs(compiled.q - python.q))),
                    float(np.max(np.abs(compiled.dq - python.dq))))
        speed = max(speed, float(np.max(np.abs(python.dq))))
    assert worst < 1e-11
    assert speed > 0.1  # it moved


def test_a_library_that_disagrees_with_the_python_path_is_refused(ur5) -> None:
    """The check at creation: the library stepping a model that is not the reference's (here
    2 kg more at the tool) is refused, with the figure, and a plant would then use Python."""
    light = ur5.build_model(0.0)
    heavy = Integrator(ur5.build_model(2.0), viscous=np.zeros(6), coulomb=np.zeros(6), coulomb_velocity=0.01)
    stepper, why = native.NativeTanh.create(light, viscous=np.zeros(6), coulomb=np.zeros(6),
                                            coulomb_velocity=0.01, reference=heavy)
    assert stepper is None
    assert why.startswith("the library disagrees with the Python path on ") and "relative" in why, why
    same = Integrator(light, viscous=np.zeros(6), coulomb=np.zeros(6), coulomb_velocity=0.01)
    stepper, why = native.NativeTanh.create(light, viscous=np.zeros(6), coulomb=np.zeros(6),
                                            coulomb_velocity=0.01, reference=same)
    assert stepper is not None and why == ""


def test_the_librarys_name_follows_its_source(tmp_path: Path, monkeypatch) -> None:
    """A library built from other code (an older checkout, another Pinocchio) is never loaded:
    its file name carries the source's digest."""
    monkeypatch.setenv(native_build.DIR_VARIABLE, str(tmp_path))
    built = native_build.library_path()
    changed = tmp_path / "substep.cpp"
    changed.write_text(native_build.SOURCE.read_text() + "\n// changed\n")
    monkeypatch.setattr(native_build, "SOURCE", changed)
    assert native_build.library_path() != built and native_build.library_path().parent == tmp_path


def test_the_librarys_name_does_not_follow_where_the_checkout_lies(tmp_path: Path, monkeypatch) -> None:
    """The same source in another checkout (a clone, a worktree) on the same environment
    finds the library built from it. Before, the digest had the source's absolute path in it:
    each checkout built its own, and each build removed the other's as stale."""
    built = native_build.library_path()
    elsewhere = tmp_path / "another_checkout" / "substep.cpp"
    elsewhere.parent.mkdir()
    elsewhere.write_bytes(native_build.SOURCE.read_bytes())
    monkeypatch.setattr(native_build, "SOURCE", elsewhere)
    assert native_build.library_path() == built


def test_a_missing_library_says_how_to_build_it(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(native_build.DIR_VARIABLE, str(tmp_path))
    native._library.cache_clear()
    try:
        assert "not built" in native.unavailable() and "make setup" in native.unavailable()
        plant = ArmPlant(robot("ur5"), sample_time=T)
        assert not plant.compiled and plant.integration.startswith("Python: not built")
        monkeypatch.setenv(native.SWITCH_VARIABLE, "0")
        native._library.cache_clear()
        assert native.unavailable() == f"{native.SWITCH_VARIABLE}=0"
    finally:
        monkeypatch.undo()
        native._library.cache_clear()
    assert math.isfinite(ArmPlant(robot("ur5"), sample_time=T).step([0.0] * 6)[0])
