from glob import glob

from setuptools import find_packages, setup

package_name = "mobi_planner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
        ("share/" + package_name + "/plans", glob("plans/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Mobi developers",
    maintainer_email="mobi@example.com",
    description="Hierarchical route search, paths and missions.",
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)
