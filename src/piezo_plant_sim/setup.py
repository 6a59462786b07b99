"""ament_python package piezo_plant_sim.

Executables install to lib/piezo_plant_sim (setup.cfg) so that `ros2 run` finds them.
"""


from setuptools import find_packages, setup

package_name = "piezo_plant_sim"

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
        "Piezoelectric tube actuator simulator: hysteresis, the paper's measured dynamics (Tables "
        "1-2) and sensor noise, as a lifecycle node with DAQ semantics; a scanning probe's height signal at the "
        "simulated tip position (probe_sim)."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "tube_sim = piezo_plant_sim.tube_sim_node:main",
            "probe_sim = piezo_plant_sim.probe_sim_node:main",
        ],
    },
)
