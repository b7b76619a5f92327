"""Integration fixtures: start a profile through the real launcher, as real processes.

``launched(profile, world=None, rate=0, sets=(), record=False)`` starts
``python -m mobi_launch.cli launch PROFILE --domain <session domain> --run-dir <tmp>/...`` as a
subprocess, waits (event-driven, bounded) until the launcher reports every node started and
every node is in the ROS graph (and, with a simulator, until the probe's clock runs on
/clock), and returns a :class:`Launched` (``run_dir``, ``probe``, and the
:class:`mobi_launch.harness.LaunchedRun` methods: ``run_yaml``, ``node_pid``, ``kill_node``,
``wait_for``, ``stop`` ...). On teardown it stops the launcher (SIGINT) and asserts that no process
of the run is left. When a test fails, its report carries the tail of every node's log.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

import pytest

from mobi_launch.harness import LaunchedRun, log_sections
from mobi_launch.profile import find_profile, load_profile

START_TIMEOUT = 60.0   # [s] wall: starting every node on a loaded 2-core machine
STOP_TIMEOUT = 40.0    # [s] wall: the launcher's own escalation is bounded well inside this
LOG_TAIL_LINES = 40


class Launched:
    """A running profile: ``run`` (the launcher subprocess), ``probe`` (a Probe on its domain)."""

    def __init__(self, run: LaunchedRun, probe: Any):
        self.run = run
        self.probe = probe
        self.run_dir: Path = run.run_dir

    def __getattr__(self, name: str) -> Any:
        return getattr(self.run, name)

    def stop(self, timeout: float = STOP_TIMEOUT) -> int:
        """Stop the launcher (SIGINT) and return its exit code."""
        return self.run.stop(timeout)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    runs: list[LaunchedRun] = getattr(item, "_mobi_runs", [])
    if report.failed and runs:
        report.sections.extend(log_sections(runs, LOG_TAIL_LINES))


@pytest.fixture
def launched(request, tmp_path, ros_domain_id):
    runs: list[LaunchedRun] = []
    stacks: list[Launched] = []
    request.node._mobi_runs = runs

    def start(profile: str | Path, world: str | Path | None = None, rate: float | None = 0.0,
              sets: Iterable[str] = (), record: bool = False, use_sim_time: bool = True,
              extra_args: Iterable[str] = ()) -> Launched:
        from mobi_common.testing import Probe  # rclpy only where a stack is started
        args = ["--domain", str(ros_domain_id)]
        has_sim = load_profile(find_profile(str(profile))).sim_node is not None
        if rate is not None and has_sim:
            args += ["--rate", repr(float(rate))]
        if world is not None:
            args += ["--world", str(world)]
        for s in sets:
            args += ["--set", s]
        if record:
            args.append("--record")
        args += list(extra_args)
        run_dir = tmp_path / f"run{len(runs)}_{Path(str(profile)).stem}"
        run = LaunchedRun(profile, run_dir, args).start()
        runs.append(run)
        summary = run.wait_started(START_TIMEOUT)
        names = [n for n, rec in summary["nodes"].items() if "--ros-args" in rec["command"]]
        if record:
            from mobi_launch.cli import RECORDER_NODE
            names.append(RECORDER_NODE)
        probe = Probe(f"probe_{os.getpid()}_{len(runs)}", use_sim_time=use_sim_time,
                      domain_id=ros_domain_id)
        stack = Launched(run, probe)
        stacks.append(stack)
        probe.wait_for(lambda: set(names) <= set(probe.node.get_node_names()), START_TIMEOUT,
                       f"nodes {names} in the ROS graph")
        if use_sim_time and has_sim:   # the probe's clock runs on /clock from here on
            probe.wait_for(lambda: probe.node.get_clock().now().nanoseconds > 0, START_TIMEOUT,
                           "/clock at the probe")
        return stack

    yield start

    problems = []
    for stack in stacks:
        stack.probe.close()
    for run in runs:
        try:
            run.stop(STOP_TIMEOUT)
        except TimeoutError as e:
            problems.append(f"{run.run_dir}: the launcher did not stop: {e}")
        left = run.leftovers()
        if left:
            problems.append(f"{run.run_dir}: processes left behind: {left}")
        run.close()
    assert not problems, "\n".join(problems)
