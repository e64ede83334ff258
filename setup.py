import os
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

package_name = "clutch_ros"
node_executables = ["plant", "controller", "reference", "recorder", "estimator"]
# colcon --symlink-install runs a symlink of this file from the build directory, where README.md is absent.
here = Path(__file__).resolve().parent

setup(
    name=package_name,
    version="0.1.0",
    description="Dry-clutch launch control bench for automated manual transmissions on ROS 2",
    long_description=(here / "README.md").read_text(encoding="utf-8"),
    long_description_content_type="text/markdown",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=[package_name, package_name + ".*"]),
    package_data={package_name: ["py.typed", "data/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", [p for p in glob("config/*") if os.path.isfile(p)]),
        ("share/" + package_name + "/config/tuned", glob("config/tuned/*")),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
        # 'ros2 run clutch_ros plant' finds these in lib/clutch_ros, for colcon and pip alike.
        ("lib/" + package_name, ["scripts/" + name for name in node_executables]),
    ],
    install_requires=[
        "numpy>=1.24",
        "scipy>=1.10",
        "pyyaml>=6",
        "matplotlib>=3.6",
        "tqdm>=4.60",
        "pandas>=1.5",
        # the public Writer.flush(), which closes a chunk on the recorder's timer: not in 1.4, in 1.6.0
        "mcap>=1.6.0",
        "mcap-ros2-support>=0.5",
        # message definitions, CDR serialization and RIHS01 hashes (Typestore.fielddefs since 0.10.2)
        "rosbags>=0.10.2",
        "highspy>=1.7",
        "daqp>=0.5",
        "numba>=0.60",
        # clutch_ros tune: TPE and CMA-ES samplers (CMA-ES through cmaes), sqlite storage
        "optuna>=5.0",
        "cmaes>=0.13",
    ],
    extras_require={
        "ros": ["ros-jazzy-rclpy", "ros-jazzy-common-interfaces", "ros-jazzy-rmw-fastrtps-cpp"],
        "synthesis": ["cvxpy>=1.4", "clarabel>=0.7"],
        # sweep and build-empc --scheduler: a Dask distributed cluster
        "cluster": ["dask[distributed]>=2026.8"],
        # the tests compare type hashes with rosbags' Jazzy type store (since 0.10.4)
        "test": ["pytest>=7", "rosbags>=0.10.4"],
    },
    zip_safe=False,
    entry_points={"console_scripts": ["clutch_ros = clutch_ros.cli:main"]},
)
