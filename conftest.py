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


_collected_at = 0


@pytest.fixture(autouse=True)
def _collect_closed_ros_contexts():
    """Before every test, collect garbage: a closed private rclpy context (Probe, NodeRunner)
    sits in reference cycles, and until it is collected its DDS participant keeps the earlier
    test's nodes in the ROS graph of the domain. A later test then saw the old in-process ``base``
    and its ``base/follow_path`` server beside the real one (its first goal went to the dead one)."""
    import gc

    from mobi_common import testing
    global _collected_at
    if testing.closed_contexts != _collected_at:    # only after a test closed one (a collection costs)
        _collected_at = testing.closed_contexts
        gc.collect()
    yield
