"""`colcon build` of a clean copy of the package gives the layout `ros2 run` and `ros2 launch`
expect, and its executables run from the install prefix."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ros_helpers import ROOT, ros_env

pytestmark = pytest.mark.ros

PACKAGE = "neural_block_control"
EXECUTABLES = ["nbc", "joint_controller", "reference_generator", "computed_torque_controller", "plant_sim",
               "recorder", "player"]
COLCON = Path(sys.executable).with_name("colcon")


def source_files() -> list[str]:
    """What a commit of the working tree holds: tracked files and untracked, not ignored ones."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> Path:
    if not COLCON.exists():
        pytest.skip("colcon is not installed in this environment")
    base = tmp_path_factory.mktemp("colcon")
    source = base / "src" / PACKAGE
    for name in source_files():
        target = source / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH")}
    result = subprocess.run([str(COLCON), "--log-base", str(base / "log"), "build", "--base-paths", str(base / "src"),
                             "--build-base", str(base / "build"), "--install-base", str(base / "install")],
                            cwd=base, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return base / "install"


def installed_env(install: Path) -> dict[str, str]:
    """What sourcing install/setup.sh sets up for this package (no shell needed)."""
    env = ros_env()
    prefix = install / PACKAGE
    site = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    env["AMENT_PREFIX_PATH"] = str(prefix)
    env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])])
    return env


def test_the_install_has_the_ament_layout(install):
    prefix = install / PACKAGE
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    share = prefix / "share" / PACKAGE
    assert (share / "package.xml").is_file()
    for folder, pattern in (("config", "*.yaml"), ("launch", "*.launch.yaml"), ("urdf", "*.urdf")):
        assert list((share / folder).rglob(pattern)), folder
    assert (share / "config" / "experiments" / "paper.yaml").is_file()
    assert (share / "launch" / "paper_experiment.launch.yaml").is_file()
    for exe in EXECUTABLES:
        path = prefix / "lib" / PACKAGE / exe
        assert path.is_file() and os.access(path, os.X_OK), exe


ARGS = {  # each node refuses these parameters and exits with status 2, naming the key
    "joint_controller": (["--ros-args", "-p", "joint:=shoulder", "-p", "tau_max:=0.0"], "tau_max"),
    "reference_generator": (["--ros-args", "-p", "joint:=shoulder", "-p", "preview_points:=1"], "preview_points"),
    "plant_sim": (["--ros-args", "-p", "substeps:=0"], "substeps"),
    "computed_torque_controller": (["--ros-args", "-p", "kp:=[1.0]"], "kp"),
    "recorder": (["--ros-args", "-p", "depth:=0"], "depth"),
    "player": (["--ros-args", "-p", "rate:=0.0"], "rate"),
}


@pytest.mark.parametrize("exe", EXECUTABLES)
def test_every_console_script_runs_from_the_install(install, exe):
    env = installed_env(install)
    path = install / PACKAGE / "lib" / PACKAGE / exe
    if exe == "nbc":
        result = subprocess.run([str(path), "--help"], env=env, capture_output=True, text=True, timeout=60,
                                cwd=install)
        assert result.returncode == 0 and "run" in result.stdout
        return
    args, key = ARGS[exe]
    result = subprocess.run([str(path), *args], env=env, capture_output=True, text=True, timeout=60, cwd=install)
    assert result.returncode == 2, result.stdout + result.stderr
    assert key in result.stdout + result.stderr
    # the installed code runs, not the source tree's
    probe = subprocess.run([sys.executable, "-c", f"import {PACKAGE}; print({PACKAGE}.__file__)"], env=env,
                           capture_output=True, text=True, timeout=60, cwd=install)
    assert str(install) in probe.stdout


def test_nbc_run_uses_the_installed_executables_and_launch_file(install, tmp_path):
    env = installed_env(install)
    nbc = install / PACKAGE / "lib" / PACKAGE / "nbc"
    result = subprocess.run([str(nbc), "run", "--controller", "pid", "--duration", "0.25", "--out", str(tmp_path),
                             "--quiet"], env=env, capture_output=True, text=True, timeout=120,
                            start_new_session=True, cwd=install)
    assert result.returncode == 0, result.stdout + result.stderr
    processes = json.loads((tmp_path / "processes.json").read_text())["processes"]
    prefix = str(install / PACKAGE)
    assert all(p["argv"][0].startswith(prefix + "/lib/" + PACKAGE + "/") for p in processes), processes
    assert all(any(a.startswith(prefix + "/share/" + PACKAGE + "/config/") for a in p["argv"]) for p in processes)
    assert json.loads((tmp_path / "metrics.json").read_text())["steps"] == 100
