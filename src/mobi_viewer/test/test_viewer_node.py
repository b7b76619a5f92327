"""The viewer node in-process: ports in use are replaced by free ones (and named), or refused
with a clear error; a host that is not loopback is refused; the page serves while it runs."""
import socket
import urllib.request

import pytest
from rclpy.parameter import Parameter

from mobi_common.testing import NodeRunner
from mobi_viewer.viewer_node import ViewerNode, ViewerSettings


def _taken():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    return s, s.getsockname()[1]


def test_ports_in_use_fall_back_to_free_ones():
    s1, p1 = _taken()
    s2, p2 = _taken()
    try:
        runner = NodeRunner(lambda ctx: ViewerNode(context=ctx, parameter_overrides=[
            Parameter("port", value=p1), Parameter("http_port", value=p2)]))
        try:
            node = runner.node
            assert node.ws_url.startswith("ws://127.0.0.1:") and node.ws_url != f"ws://127.0.0.1:{p1}"
            assert node.page_url != f"http://127.0.0.1:{p2}/"
            html = urllib.request.urlopen(node.page_url, timeout=10).read().decode()
            assert "mobiState" in html
        finally:
            runner.close()
    finally:
        s1.close()
        s2.close()


def test_port_in_use_without_fallback_is_a_clear_error():
    import rclpy
    from rclpy.context import Context
    s, p = _taken()
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ValueError, match=f"cannot serve the status page on 127.0.0.1:{p}"):
            ViewerNode(context=ctx, parameter_overrides=[Parameter("port", value=0), Parameter("http_port", value=p),
                                                         Parameter("port_fallback", value=False)])
    finally:
        rclpy.try_shutdown(context=ctx)
        s.close()


def test_settings_refuse_a_host_beyond_localhost():
    with pytest.raises(ValueError, match="localhost only"):
        ViewerSettings(host="0.0.0.0")
    with pytest.raises(ValueError, match="rate"):
        ViewerSettings(rate=0.0)
    assert ViewerSettings(host="::1").host == "::1"
