"""ament_python package piezo_model: the pure model every other package builds on (no rclpy, no executables)."""

from setuptools import find_packages, setup

package_name = "piezo_model"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    package_data={package_name: ["models/*.yaml", "config/*.yaml"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Piezo positioning maintainers",
    maintainer_email="maintainers@piezo-positioning.org",
    description=("The model of the piezo positioning rig: dynamics, amplifiers, hysteresis, sensor, inverse, "
                 "parameters."),
    license="Apache-2.0",
)
