"""Session-wide isolation for every test: its own ROS domain, localhost-only discovery, fast
discovery profile. Child processes started by tests inherit this environment."""
import os

import pytest

from mobi_common.testing import isolated_ros_env, pick_domain_id


def _session_domain() -> int:
    """pick_domain_id spreads sessions by pid; two pytest-xdist workers (each its own pid) could
    still land on one domain. Workers of one run share the controller's pid (their parent), so
    spread by that and the worker number: gw0, gw1, ... get distinct domains (13 * k mod 100 != 0
    for k < 100)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw"):
        return pick_domain_id(worker)
    return 1 + (os.getppid() * 7 + (int(worker[2:]) + 1) * 13) % 100


_env = isolated_ros_env(_session_domain())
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
