"""node_util.ThreadedGoals: an action server's goals run in worker threads while the node spins in
one thread, and end with the state the worker chose (succeeded, canceled, aborted; aborted when it
raised), under both executors a node may spin in (MOBI_EXECUTOR). The executor is not kept busy
while a goal runs: the old ``async`` execute callback that awaited the worker had rclpy's
EventsExecutor poll it in a busy loop."""
import threading

import pytest
import rclpy
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient, ActionServer, CancelResponse
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from mobi_common.node_util import ThreadedGoals, call_in_executor
from mobi_interfaces.action import Sense


@pytest.fixture(params=["single", "events"])
def rig(request):
    """A server node spun by the executor under test (its own thread) and a client node spun by a
    SingleThreadedExecutor (another thread); the worker's behaviour is chosen by the goal's frame name."""
    ctx = Context()
    rclpy.init(context=ctx)
    server = Node("threaded_goals_server", context=ctx)
    client_node = Node("threaded_goals_client", context=ctx)
    release = threading.Event()
    cancel_asked = threading.Event()
    threads = []

    def on_cancel(_):
        cancel_asked.set()
        return CancelResponse.ACCEPT

    def work(goal):
        threads.append(threading.current_thread().name)
        name = goal.request.frame_name
        goal.publish_feedback(Sense.Feedback(stage="working", progress=0.5))
        if name == "raise":
            raise RuntimeError("the worker failed")
        if name == "wait_cancel":
            cancel_asked.wait(20.0)         # deliver runs after the cancel's task: CANCELING by then
            goal.canceled()
            return Sense.Result(message="canceled as asked")
        if name == "hold":
            release.wait(20.0)
        if name == "abort":
            goal.abort()
            return Sense.Result(message="gave up")
        if name == "no_outcome":
            return Sense.Result(message="forgot to say")
        goal.succeed()
        return Sense.Result(success=True, message=f"done {name}")

    goals = ThreadedGoals(server, work, name="sense_worker")
    ActionServer(server, Sense, "tg_sense", goals.deliver, handle_accepted_callback=goals.accepted,
                 cancel_callback=on_cancel)
    if request.param == "events":          # as make_executor builds it, in this test's context
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor(context=ctx)
    else:
        ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(server)
    stop = threading.Event()

    def spin(e):
        while not stop.is_set() and ctx.ok():
            e.spin_once(timeout_sec=0.05)
    cex = SingleThreadedExecutor(context=ctx)
    cex.add_node(client_node)
    spinners = [threading.Thread(target=spin, args=(e,), daemon=True) for e in (ex, cex)]
    for t in spinners:
        t.start()
    client = ActionClient(client_node, Sense, "tg_sense")
    assert client.wait_for_server(timeout_sec=60.0)   # discovery, bounded: slow only on a loaded machine
    try:
        yield client, release, threads
    finally:
        release.set()
        stop.set()
        for t in spinners:
            t.join(5.0)
        server.destroy_node()
        client_node.destroy_node()
        rclpy.shutdown(context=ctx)


def _send(client, name, feedback=None):
    done = threading.Event()
    box = {"answered": threading.Event()}

    def on_goal(f):
        box["handle"] = h = f.result()
        box["answered"].set()
        if not h.accepted:
            done.set()
            return
        h.get_result_async().add_done_callback(lambda r: (box.__setitem__("result", r.result()), done.set()))
    # sent from the client's executor thread: rclpy's ActionClient races its own response handling
    # when a goal is sent from another thread (node_util.call_in_executor)
    call_in_executor(client._node, lambda: client.send_goal_async(
        Sense.Goal(frame_name=name), feedback_callback=feedback)).add_done_callback(on_goal)
    return box, done


def _result(client, name, feedback=None):
    box, done = _send(client, name, feedback)
    assert done.wait(20.0), f"no result for {name}"
    return box["result"]


def test_a_goal_succeeds_in_a_worker_thread_with_its_result_and_feedback(rig):
    client, _, threads = rig
    fb = []
    r = _result(client, "ok", lambda m: fb.append(m.feedback.stage))
    assert r.status == GoalStatus.STATUS_SUCCEEDED
    assert r.result.success and r.result.message == "done ok"
    assert threads == ["sense_worker"]
    assert fb == ["working"]


def test_abort_cancel_no_outcome_and_a_raising_worker_end_as_they_should(rig):
    client, _, _ = rig
    r = _result(client, "abort")
    assert (r.status, r.result.message) == (GoalStatus.STATUS_ABORTED, "gave up")
    r = _result(client, "no_outcome")                  # no terminal state chosen: aborted
    assert (r.status, r.result.message) == (GoalStatus.STATUS_ABORTED, "forgot to say")
    r = _result(client, "raise")                       # rclpy logs the error and aborts
    assert r.status == GoalStatus.STATUS_ABORTED
    box, done = _send(client, "wait_cancel")
    assert box["answered"].wait(20.0), "the goal was not answered"
    call_in_executor(client._node, box["handle"].cancel_goal_async)
    assert done.wait(20.0)
    assert box["result"].status == GoalStatus.STATUS_CANCELED
    assert box["result"].result.message == "canceled as asked"


def test_the_executor_serves_other_goals_while_one_runs(rig):
    client, release, _ = rig
    held, held_done = _send(client, "hold")
    r = _result(client, "second")                      # answered while "hold" still runs
    assert r.status == GoalStatus.STATUS_SUCCEEDED and not held_done.is_set()
    release.set()
    assert held_done.wait(20.0)
    assert held["result"].status == GoalStatus.STATUS_SUCCEEDED
