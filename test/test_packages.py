"""Every package under src/ is a valid ROS 2 package that would build in a colcon workspace."""
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = sorted(p for p in (ROOT / "src").iterdir() if (p / "package.xml").is_file())


def test_all_packages_found():
    names = {p.name for p in PACKAGES}
    assert {"mobi_interfaces", "mobi_common", "mobi_sim", "mobi_base"} <= names


@pytest.mark.parametrize("pkg", PACKAGES, ids=lambda p: p.name)
def test_package_xml_validates(pkg):
    manifest = parse_package(str(pkg))  # raises InvalidPackage on a bad manifest
    manifest.validate()
    assert manifest.package_format == 3
    assert manifest.name == pkg.name
    build_type = manifest.get_build_type()
    if build_type == "ament_python":
        assert (pkg / "setup.py").is_file()
        assert (pkg / "resource" / pkg.name).is_file(), "ament resource marker missing"
        assert (pkg / pkg.name / "__init__.py").is_file()
    else:
        assert build_type == "ament_cmake"
        assert (pkg / "CMakeLists.txt").is_file()
    # ROS2_ON_PYPI.md: <depend>X</depend> next to <exec_depend>X</exec_depend> fails validation
    root = ET.parse(pkg / "package.xml").getroot()
    depend = {e.text for e in root.iter("depend")}
    exec_depend = {e.text for e in root.iter("exec_depend")}
    assert not depend & exec_depend

@pytest.mark.parametrize("pkg", PACKAGES, ids=lambda p: p.name)
def test_workspace_reaches_package(pkg):
    link = ROOT / "ros2_ws" / "src" / pkg.name
    assert link.exists() and link.resolve() == pkg.resolve()


def test_interfaces_importable():
    from mobi_interfaces.action import FollowPath, GoTo, Sense
    from mobi_interfaces.msg import (BumperState, ContactArray, EStop, SonarFeatures, SonarScan,
                                     VerticalEdgeArray, WorldModel)
    from mobi_interfaces.srv import LoadMap, NewFrame, SaveMap

    assert len(BumperState().pressed) == 12
    assert FollowPath.Goal.MODE_SMOOTH_DRIVER == 1
    assert len(NewFrame.Response().transform.covariance) == 9
    for t in (ContactArray, EStop, SonarFeatures, SonarScan, VerticalEdgeArray, WorldModel, GoTo, Sense,
              LoadMap, SaveMap):
        assert t is not None
