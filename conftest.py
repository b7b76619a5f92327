"""Session-wide isolation for every test: its own ROS domain, localhost-only discovery, fast
discovery profile. Child processes started by tests inherit this environment."""
import os

import pytest

from mobi_common.testing import isolated_ros_env, pick_domain_id

_env = isolated_ros_env(pick_domain_id(os.environ.get("PYTEST_XDIST_WORKER", "")))
os.environ.update(_env)


@pytest.fixture(scope="session")
def ros_domain_id() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])
