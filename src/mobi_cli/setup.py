from setuptools import find_packages, setup

package_name = "mobi_cli"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Mobi developers",
    maintainer_email="mobi@example.com",
    description="ros2cli's verbs on rclpy (topic, node, param, service, action) and a keyboard teleop.",
    license="Apache-2.0",
    entry_points={"console_scripts": [
        "mobi_topic = mobi_cli.topic:main",
        "mobi_teleop = mobi_cli.teleop:main",
    ]},
)
