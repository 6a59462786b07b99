"""ament_python package piezo_bringup.

Executables install to lib/piezo_bringup (setup.cfg) so that `ros2 run` finds them.
"""

from glob import glob

from setuptools import find_packages, setup

package_name = "piezo_bringup"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.xml") + glob("config/*.json")),
        # The live view's page, bundled by `make build` (npm ci + esbuild in web/); absent when it was
        # not built (no node/npm): the node then answers 503 and says why.
        ("share/" + package_name + "/web", sorted(glob("web/dist/*"))),
        ("bin", ["scripts/piezo-launch"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Piezo positioning maintainers",
    maintainer_email="maintainers@piezo-positioning.org",
    description=(
        "The run layer of the piezo positioning stack: graph description, launch file, launcher, "
        "tracking monitor, rosbag2 recorder, relay, live view (Foxglove WebSocket), analysis of recorded runs."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "tracking_monitor = piezo_bringup.monitor_node:main",
            "recorder = piezo_bringup.recorder_node:main",
            "launcher = piezo_bringup.launcher:main",
            "relay = piezo_bringup.relay_node:main",
            "live_view = piezo_bringup.live_view_node:main",
        ],
    },
)
