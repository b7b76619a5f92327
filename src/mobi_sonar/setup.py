from glob import glob

from setuptools import find_packages, setup

package_name = "mobi_sonar"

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
    description="Sonar interpretation: scans to lines, corners, free space, specularities, patches.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["sonar_node = mobi_sonar.sonar_node:main"]},
)
