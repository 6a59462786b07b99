"""ament_python package piezo_experiments: ``piezo-experiment`` (also ``ros2 run piezo_experiments experiment``)."""

from setuptools import find_packages, setup

package_name = "piezo_experiments"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("bin", ["scripts/piezo-experiment"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Piezo positioning maintainers",
    maintainer_email="maintainers@piezo-positioning.org",
    description="The paper's experiments through the node graph, their figures, and the benchmarks.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "experiment = piezo_experiments.cli:main",
            "bench = piezo_experiments.bench.cli:main",
        ],
    },
)
