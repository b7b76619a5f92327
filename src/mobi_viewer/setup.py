from glob import glob

from setuptools import find_packages, setup

package_name = "mobi_viewer"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["static/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Mobi developers",
    maintainer_email="mobi@example.com",
    description="The live view: a Foxglove WebSocket server and the local status page.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["viewer_node = mobi_viewer.viewer_node:main"]},
)
