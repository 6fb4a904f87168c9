from setuptools import find_packages, setup

package_name = "softarm_experiment"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer="softarm developers",
    maintainer_email="softarm-dev@example.com",
    description="The paper's batch experiment (learners trained and evaluated in-process on the simulated arm) "
    "and sweeps of it over seeds, methods and arms.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "softarm-experiment = softarm_experiment.cli:main",
            "softarm-sweep = softarm_experiment.sweep_cli:main",
        ],
    },
)
