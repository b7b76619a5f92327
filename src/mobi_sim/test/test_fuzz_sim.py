"""Fuzz: the ``sim`` node's inputs in-process (wheels/command free running and in lockstep,
lockstep/ack, pan_tilt/command of the camera device) with hypothesis-made messages. Each case is
either valid (applied) or a counted rejection with nothing applied; never an exception."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_sim.sim_node import SimNode

WHEELS = ["wheel_0", "wheel_1", "wheel_2"]


def _command():
    """(JointState, valid) with names and velocities of any length and value."""
    names = st.one_of(st.permutations(WHEELS), st.lists(fuzz.names(*WHEELS), max_size=5))
    vel = st.one_of(st.lists(fuzz.finite_float(), min_size=3, max_size=3), fuzz.float_lists(5),
                    st.just([1.0] * 20000))

    @st.composite
    def build(draw):
        n, v = list(draw(names)), list(draw(vel))
        m = JointState(name=n, velocity=v)
        fuzz.set_stamp(m.header, draw(fuzz.stamps()))
        valid = sorted(n) == WHEELS and len(v) == 3 and all(np.isfinite(v))
        return m, valid
    return build()


@pytest.fixture(scope="module")
def sim():
    with fuzz.in_process(SimNode, {"rate": 0.0, "devices": ["cameras"]}) as node:
        yield node


@pytest.fixture(scope="module")
def sim_lockstep():
    with fuzz.in_process(SimNode, {"rate": 0.0, "devices": ["none"],
                                   "lockstep.participants": ["base", "worldmodel"]}) as node:
        node._barrier.expect(10_000_000, 0.0)      # a tick open at t = 10 ms: answers are taken
        yield node


@fuzz.fuzz_settings(150)
@given(case=_command())
def test_fuzz_wheels_command(sim, case):
    msg, valid = case
    before, cmd = fuzz.rejected(sim), sim._cmd.copy()
    with fuzz.no_crash("sim:sub:wheels/command"):
        sim._on_command(msg)
    if valid:
        assert fuzz.rejected(sim) == before
        want = np.zeros(3)
        for n, v in zip(msg.name, msg.velocity):
            want[WHEELS.index(n)] = v
        assert np.array_equal(sim._cmd, want)
    else:
        assert fuzz.rejected(sim) == before + 1, "garbage accepted without a counted rejection"
        assert np.array_equal(sim._cmd, cmd), "a rejected command changed the motors' set-point"


@fuzz.fuzz_settings(100)
@given(case=_command(), ack=st.tuples(fuzz.frame_ids("worldmodel", "base", "planner"), fuzz.stamps()))
def test_fuzz_lockstep_answers(sim_lockstep, case, ack):
    node = sim_lockstep
    msg, valid = case
    before = fuzz.rejected(node)
    with fuzz.no_crash("sim:sub:wheels/command(lockstep)"):
        node._on_command(msg)
    if not valid:
        assert fuzz.rejected(node) == before + 1
    h = Header(frame_id=ack[0])
    fuzz.set_stamp(h, ack[1])
    before = fuzz.rejected(node)
    with fuzz.no_crash("sim:sub:lockstep/ack"):
        node._on_ack(h)
    if ack[0] != "worldmodel":
        assert fuzz.rejected(node) == before + 1, f"ack from {ack[0]!r} not counted"


@fuzz.fuzz_settings(100)
@given(names=st.one_of(st.just([]), st.lists(fuzz.names("pan", "tilt"), max_size=4)), pos=fuzz.float_lists(4))
def test_fuzz_pan_tilt_command(sim, names, pos):
    cam = dict(sim.devices)["cameras"]
    before = sum(cam.diag.counts.values())
    with fuzz.no_crash("sim:sub:pan_tilt/command"):
        cam._on_command(JointState(name=names, position=pos))
    n = names if names else ["pan", "tilt"][: len(pos)]
    valid = (len(n) == len(pos) and n and all(x in ("pan", "tilt") for x in n)
             and all(np.isfinite(pos)))
    if not valid:
        assert sum(cam.diag.counts.values()) > before
    target = np.asarray(cam.head.target, float)
    assert np.all(np.isfinite(target)), "a non-finite head target was taken"
