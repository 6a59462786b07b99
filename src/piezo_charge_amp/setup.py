"""ament_python package piezo_charge_amp.

Executables install to lib/piezo_charge_amp (setup.cfg) so that `ros2 run` finds them.
"""


from setuptools import find_packages, setup

package_name = "piezo_charge_amp"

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
        "Voltage, charge and DC-accurate grounded-load charge amplifier emulation (paper eqs. 1-5) "
        "as a lifecycle node."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "amplifier = piezo_charge_amp.amplifier_node:main",
        ],
    },
)
