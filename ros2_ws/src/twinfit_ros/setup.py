from setuptools import find_packages, setup

package_name = "twinfit_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="twinfit developers",
    maintainer_email="dev@twinfit.example.org",
    description="twinfit rclpy nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "planner_node = twinfit_ros.planner_node:main",
            "trajectory_streamer = twinfit_ros.trajectory_streamer:main",
            "fake_ur_driver = twinfit_ros.fake_ur_driver:main",
            "fake_robotiq = twinfit_ros.fake_robotiq:main",
            "recorder = twinfit_ros.recorder:main",
            "replay = twinfit_ros.replay:main",
            "suite = twinfit_ros.suite:main",
        ],
    },
)
