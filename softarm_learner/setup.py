from glob import glob

from setuptools import find_packages, setup

package_name = "softarm_learner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer="softarm developers",
    maintainer_email="softarm-dev@example.com",
    description=(
        "Learners of CPG parameters for desired periodic tip trajectories (CACLA, local-linear inverse, "
        "Broyden refinement) and learner_node; no simulator."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "learner_node = softarm_learner.learner_node:main",
        ],
    },
)
