from setuptools import find_packages, setup

package_name = "softarm_ros"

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
    description="ROS 2 glue shared by every softarm node: the graph's names and QoS, the node main, one parameter "
    "system, labelled arrays, stamps, JointState parsing, diagnostics, bags.",
    license="Apache-2.0",
)
