"""ament_python package piezo_daq.

Executables install to lib/piezo_daq (setup.cfg) so that `ros2 run piezo_daq daq_driver` finds them.
"""

from glob import glob

from setuptools import find_packages, setup

package_name = "piezo_daq"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Piezo positioning maintainers",
    maintainer_email="maintainers@piezo-positioning.org",
    description=(
        "NI-DAQmx driver for the piezo tube as a lifecycle node, and an NI-DAQmx device emulator "
        "serving NI's gRPC protocol with the amplifier and tube behind each AO channel."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "daq_driver = piezo_daq.driver_node:main",
            "daq_emulator = piezo_daq.emulator.cli:main",
        ],
    },
)
