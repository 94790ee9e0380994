"""ament_python package: the console scripts land in lib/neural_block_control (setup.cfg),
which is where `ros2 run neural_block_control <exe>` looks."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "neural_block_control"


def tree(folder: str, pattern: str) -> list[tuple[str, list[str]]]:
    """data_files entries that keep the folder layout under share/<package>/."""
    by_dir: dict[str, list[str]] = {}
    for path in sorted(glob(f"{folder}/**/{pattern}", recursive=True)):
        parent = path.rsplit("/", 1)[0]
        by_dir.setdefault(f"share/{PACKAGE}/{parent}", []).append(path)
    return sorted(by_dir.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *tree("config", "*.yaml"),
        *tree("config", "*.xml"),
        *tree("launch", "*.yaml"),
        *tree("urdf", "*.urdf"),
    ],
    package_data={PACKAGE: ["py.typed"], "sim_plant": ["native/*.cpp"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="neural_block_control maintainers",
    maintainer_email="maintainers@neural-block-control.invalid",
    description="Decentralized neural block control (RHONN + EKF + block control) for ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "nbc = neural_block_control.app.cli:main",
            "joint_controller = neural_block_control.nodes.joint_controller_node:main",
            "reference_generator = neural_block_control.nodes.reference_node:main",
            "computed_torque_controller = neural_block_control.nodes.computed_torque_node:main",
            "recorder = neural_block_control.nodes.recorder_node:main",
            "player = neural_block_control.nodes.player_node:main",
            "plant_sim = neural_block_control.nodes.plant_node:main",
            "udp_bridge = neural_block_control.nodes.udp_bridge_node:main",
            "drive_emulator = neural_block_control.app.drive_emulator:main",
            "ros2_control_bridge = neural_block_control.nodes.ros2_control_bridge:main",
            "ros2_control_standin = neural_block_control.nodes.ros2_control_standin:main",
        ],
    },
)
