"""The whole stack over topics and services: solved episodes on every env and entity source, a
refusal of the planner in one line, a planner restart, clean process stops."""
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter

from ha_lab.cli import main as ha_main
from ha_lab.cli.run_stack import main as run_stack_main
from ha_lab.cli.stack import run_stack
from ha_lab.cli.stack_config import StackConfig
from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import msg_to_status
from ha_msgs_py.envs import ENV_NAMES
from ha_msgs_py.errors import OperationError
from ha_msgs_py.vocabulary import ENTITY_SOURCES
from ha_planner.node import PlannerNode
from ha_planner.shipped import default_graph_dir
from ha_sim_bridge.node import SimBridgeNode

from ros_harness import RosHarness, sigint_default
from stack_helpers import oracle_graph

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(180)


def test_in_process_stack_solves_block_rearrange_with_oracle_entities(tmp_path):
    lines = []
    gif = tmp_path / "stack.gif"
    results = run_stack(StackConfig.of(objects=5, episodes=2, graph=str(oracle_graph()),
                                       in_process=True), report=lines.append, gif=str(gif))
    assert [r.terminated for r in results] == [True, True]
    assert [r.fractional_success for r in results] == [1.0, 1.0]
    assert all(r.step <= r.horizon for r in results) and "fractional success 1.00" in lines[0]
    assert gif.stat().st_size > 0 and str(gif) in lines[-1]


def test_in_process_stack_solves_the_partial_setting():
    """setting:=partial: a random subset of the objects is in the goal image; only those count.

    The run quiets its nodes' loggers and leaves them as it found them (a later node in the same
    process logs at INFO again)."""
    import rclpy.logging

    rclpy.logging.set_logger_level("planner", rclpy.logging.LoggingSeverity.DEBUG)
    results = run_stack(StackConfig.of(objects=6, setting="partial", episodes=3, seed=2,
                                       graph=str(oracle_graph()), in_process=True),
                        report=lambda line: None)
    assert rclpy.logging.get_logger_level("planner") == rclpy.logging.LoggingSeverity.DEBUG
    assert rclpy.logging.get_logger_level("sim_bridge") == rclpy.logging.LoggingSeverity.UNSET
    rclpy.logging.set_logger_level("planner", rclpy.logging.LoggingSeverity.UNSET)
    assert [r.fractional_success for r in results] == [1.0, 1.0, 1.0]
    assert all(r.terminated for r in results)
    constrained = [r.num_constraints for r in results]
    assert all(1 <= c <= 6 for c in constrained) and min(constrained) < 6, constrained


def _shipped(env: str) -> bool:
    from ha_perception.api import default_checkpoint

    return default_graph_dir(env, "dslate").is_dir() and default_checkpoint(env).is_dir()


#: (objects, task seed, Alg. 2 preset): a task per env and entity source that the shipped
#: graph (and, for dslate, checkpoint) solves at the env's own image size (found once by hand; on
#: tabletop the paper's control solves few tasks, the extended one most)
SOLVED_TASKS = {
    ("block-rearrange", "oracle"): (4, 0, "paper"), ("block-rearrange", "dslate"): (4, 0, "paper"),
    ("block-stack", "oracle"): (4, 0, "paper"), ("block-stack", "dslate"): (4, 1, "paper"),
    ("tabletop-rearrange", "oracle"): (4, 0, "extended"),
    ("tabletop-rearrange", "dslate"): (4, 3, "extended"),
    ("tabletop-rearrange-continuous", "oracle"): (4, 0, "extended"),
    ("tabletop-rearrange-continuous", "dslate"): (4, 0, "extended")}


def test_every_env_and_entity_source_has_a_solved_task():
    assert sorted(SOLVED_TASKS) == sorted((e, s) for e in ENV_NAMES for s in ENTITY_SOURCES)


@pytest.mark.parametrize("env, entities", sorted(SOLVED_TASKS))
def test_in_process_stack_on_its_defaults_solves_a_task_of_every_env(env, entities):
    """The stack's defaults on every env and entity source: the shipped graph (and checkpoint),
    the env's own image size (block-stack's is 96, which a re-declared default of 64 once broke:
    the planner refused every slot state and the run timed out)."""
    if entities == "dslate" and not _shipped(env):
        pytest.skip(f"no shipped dSLATE checkpoint and graph for {env}")
    objects, seed, preset = SOLVED_TASKS[env, entities]
    results = run_stack(StackConfig.of(env=env, objects=objects, seed=seed, episodes=1,
                                       entities=entities, preset=preset, in_process=True,
                                       episode_timeout=60.0), report=print)
    assert results[0].terminated and results[0].fractional_success == 1.0
    assert results[0].step <= results[0].horizon


#: the planner's refusal when block-stack's camera is 64 px, not its own 96 (the shipped graph's)
REFUSED = (r"planner: (current|goal) slot states refused: slot states have attn of width 256, "
           r"but the graph's nodes have 576")


def test_a_refusal_of_the_planner_stops_the_stack_at_once_with_its_reason():
    with pytest.raises(OperationError, match=f"^{REFUSED}$"):
        run_stack(StackConfig.of(env="block-stack", image_size=64, episodes=1, in_process=True,
                                 episode_timeout=60.0), report=print)


def test_run_stack_and_ha_demo_say_the_planners_refusal_in_one_line(capsys, tmp_path):
    argv = ["--env", "block-stack", "--image-size", "64", "--episodes", "1", "--in-process"]
    assert run_stack_main(argv) == 2
    err = capsys.readouterr().err
    assert re.fullmatch(f"run_stack: error: {REFUSED}\n", err), err
    small = oracle_graph(episodes=40, image_size=32)  # 8 x 8 tokens: block-rearrange's are 16 x 16
    assert ha_main(["demo", "--graph", str(small), "--entities", "oracle", "--objects", "4",
                    "--episodes", "1", "--in-process", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    demo = (r"ha demo: error: planner: (current|goal) slot states refused: slot states have attn "
            r"of width 256, but the graph's nodes have 64\n")
    assert re.fullmatch(demo, err), err


def test_planner_restart_mid_episode_still_finishes():
    with RosHarness() as ros:
        params = [Parameter(k, value=v) for k, v in
                  dict(objects=8, entities="oracle", seed=4, republish_period=0.0).items()]
        ros.add(SimBridgeNode(context=ros.context, parameter_overrides=params))
        status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)

        def planner():
            overrides = [Parameter("graph", value=str(oracle_graph())),
                         Parameter("mode", value="auto"),
                         Parameter("entities", value="oracle")]
            return ros.add(PlannerNode(context=ros.context, parameter_overrides=overrides))

        def last():
            return msg_to_status(status.msgs[-1]) if status.msgs else None

        first = planner()
        ros.wait_for(lambda: last() and last().step >= 1, what="the first step")
        ros.remove(first)  # mid-episode: the planner goes away ...
        at_restart = last()
        assert not at_restart.done
        planner()  # ... and a new one picks up the latched slot states and status
        ros.wait_for(lambda: last().done, timeout=30, what="the episode to end")
        assert (last().terminated and last().fractional_success == 1.0
                and last().step > at_restart.step)


def _read_line_with(proc, text: str, timeout: float) -> str:
    deadline, seen = time.monotonic() + timeout, []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], deadline - time.monotonic())
        line = proc.stdout.readline() if ready else ""
        seen.append(line)
        if text in line:
            return line
        assert line or not ready, f"run_stack ended early: {''.join(seen)}"
    raise AssertionError(f"no {text!r} within {timeout} s: {''.join(seen)}")


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _wait_exit(pid: int, timeout: float) -> bool:
    """Whether process ``pid`` (not necessarily our child) exits within ``timeout`` s (a pidfd
    wait)."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], timeout)[0])
    finally:
        os.close(fd)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_separate_processes_stop_without_orphans(tmp_path, sig):
    cmd = [sys.executable, str(ROOT / "scripts/run_stack.py"), "--objects", "5", "--episodes",
           "1000", "--graph", str(oracle_graph()), "--log-dir", str(tmp_path / "logs")]
    # SIGINT's default in the child, as a terminal's: the test's own may be "ignored" (nohup)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, preexec_fn=sigint_default)
    try:
        _read_line_with(proc, "episode 1/1000", timeout=90)
        nodes = _children(proc.pid)
        assert len(nodes) == 2  # sim bridge and planner (oracle entities: no perception)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)  # what it says last, should it exit otherwise
        assert proc.returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 130), out[-2000:]
        for pid in nodes:
            assert _wait_exit(pid, timeout=15), f"node process {pid} outlived run_stack"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _converted_by_pybind11(sig):
    """A ``_run`` hit by ``sig`` while rclpy's C++ called back into Python: pybind11 hands the
    KeyboardInterrupt back as another error (seen as run_stack's exit 2 under load)."""
    def run(cfg, report, gif):
        try:
            signal.raise_signal(sig)  # its handler runs (and raises) before this returns
        except KeyboardInterrupt:
            raise RuntimeError("Unable to convert call argument '0' to Python object") from None
        raise AssertionError(f"{sig!r} did not interrupt")
    return run


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_that_pybind11_turned_into_an_error_is_still_the_interrupt(monkeypatch, sig):
    import ha_lab.cli.stack as stack

    monkeypatch.setattr(stack, "_run", _converted_by_pybind11(sig))
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    before = signal.getsignal(sig)  # rclpy's own, where an earlier test ran rclpy.init
    try:
        with pytest.raises(KeyboardInterrupt):
            run_stack(StackConfig.of())
        assert signal.getsignal(sig) is before  # put back
    finally:
        signal.signal(signal.SIGINT, previous)


def test_an_error_without_a_signal_stays_that_error(monkeypatch):
    import ha_lab.cli.stack as stack

    def run(cfg, report, gif):
        raise RuntimeError("the graph is broken")
    monkeypatch.setattr(stack, "_run", run)
    with pytest.raises(RuntimeError, match="the graph is broken"):
        run_stack(StackConfig.of())
