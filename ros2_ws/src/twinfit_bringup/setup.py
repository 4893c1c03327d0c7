from glob import glob

from setuptools import setup

package_name = "twinfit_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=[],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.py")),
        # parameter files, the RViz config and the Foxglove layout
        ("share/" + package_name + "/config",
         glob("config/*.yaml") + glob("config/*.rviz") + glob("config/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="twinfit developers",
    maintainer_email="dev@twinfit.example.org",
    description="twinfit launch files and configuration",
    license="Apache-2.0",
)
