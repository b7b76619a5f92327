from glob import glob

from setuptools import find_packages, setup

package_name = "mobi_worldmodel"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Mobi developers",
    maintainer_email="mobi@example.com",
    description="Relational world model: frames, uncertain transforms, Kalman merging, hierarchy, map store.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["worldmodel_node = mobi_worldmodel.worldmodel_node:main"]},
)
