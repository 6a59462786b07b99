"""ament_python package piezo_feedforward.

Executables install to lib/piezo_feedforward (setup.cfg) so that `ros2 run` finds them.
"""

from setuptools import find_packages, setup

package_name = "piezo_feedforward"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Piezo positioning maintainers",
    maintainer_email="maintainers@piezo-positioning.org",
    description=(
        "Trajectory generation and optimal-inverse feedforward (paper eqs. 6-8) on streamed "
        "waveform blocks."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "trajectory_generator = piezo_feedforward.trajectory_node:main",
            "feedforward = piezo_feedforward.feedforward_node:main",
        ],
    },
)
