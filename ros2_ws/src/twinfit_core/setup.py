from setuptools import find_packages, setup

package_name = "twinfit_core"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["data/*", "data/**/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="twinfit developers",
    maintainer_email="dev@twinfit.example.org",
    description="twinfit algorithms and models (pure Python, no rclpy)",
    license="Apache-2.0",
    entry_points={"console_scripts": ["twinfit = twinfit_core.cli:main"]},
)
