"""Nothing accepted that cannot work (issue #28): one in-process test per node parameter class
(checkpoint, image size, entities, counts) on the learned block-rearrange stack.

Each test solves an episode, asks for a change that cannot work, checks that it is refused with a
one-line reason while the old configuration keeps running, and solves the next episode.
"""
import json
import shutil

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import msg_to_status, stamp_ns

pytestmark = [pytest.mark.timeout(240), pytest.mark.usefixtures("one_torch_thread")]


def _shipped(env: str = "block-rearrange") -> bool:
    from ha_perception.api import default_checkpoint
    from ha_planner.shipped import default_graph_dir

    return default_graph_dir(env, "dslate").is_dir() and default_checkpoint(env).is_dir()


pytestmark.append(pytest.mark.skipif(
    not _shipped(), reason="no shipped dSLATE checkpoint and graph for block-rearrange"))


class Stack:
    """The learned stack on its defaults (sim bridge, perception, planner in auto mode)."""

    def __init__(self, ros, perception: dict | None = None, planner: dict | None = None) -> None:
        """``perception`` and ``planner``: parameters of those nodes beyond the defaults."""
        from ha_perception.node import PerceptionNode
        from ha_planner.node import PlannerNode
        from ha_sim_bridge.node import SimBridgeNode

        self.ros = ros
        self.sim = ros.add(SimBridgeNode(context=ros.context, parameter_overrides=[
            Parameter("objects", value=4), Parameter("autostart", value=False),
            Parameter("seed", value=3), Parameter("republish_period", value=0.0)]))
        self.perception = ros.add(PerceptionNode(context=ros.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in (perception or {}).items()]))
        self.planner = ros.add(PlannerNode(context=ros.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in ({"mode": "auto"} | (planner or {})).items()]))
        self.status = ros.listen(DiagnosticArray, topics.EPISODE_STATUS, qos.LATCHED)
        self.goals = ros.listen(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
        self.episode = -1

    def last(self):
        return msg_to_status(self.status.msgs[-1]) if self.status.msgs else None

    def solve(self, at_least: float = 1.0) -> None:
        """Reset and wait until the episode ends, solved (or with ``at_least`` of its
        constraints satisfied)."""
        self.episode += 1
        answer = self.ros.call(Trigger, topics.RESET_SERVICE)
        assert answer.success, answer.message
        assert json.loads(answer.message)["episode"] == self.episode
        self.ros.wait_for(lambda: self.last() and self.last().episode == self.episode
                          and self.last().done, timeout=60, what=f"episode {self.episode} ends")
        if at_least == 1.0:
            assert self.last().terminated
        assert self.last().fractional_success >= at_least, self.last()


def _refused(node, **values) -> str:
    before = {name: node.get_parameter(name).value for name in values}
    result = node.set_parameters([Parameter(k, value=v) for k, v in values.items()])[0]
    assert result.successful is False
    assert "\n" not in result.reason and result.reason
    assert {name: node.get_parameter(name).value for name in values} == before
    return result.reason


@pytest.fixture
def nan_checkpoint(tmp_path):
    """The shipped checkpoint's config with every floating weight NaN."""
    import torch

    from ha_perception.api import default_checkpoint
    from ha_perception.checkpoint import atomic_save

    src = default_checkpoint("block-rearrange")
    shutil.copy(src / "config.json", tmp_path / "config.json")
    state = torch.load(src / "model.pt", map_location="cpu", weights_only=True)
    state = state.get("model", state)
    atomic_save({k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
                 for k, v in state.items()}, tmp_path / "model.pt")
    return tmp_path


def test_a_checkpoint_with_nan_weights_is_refused_naming_the_file(ros, nan_checkpoint, tmp_path,
                                                                  capsys):
    stack = Stack(ros)
    stack.solve()
    model = stack.perception.model
    reason = _refused(stack.perception, checkpoint=str(nan_checkpoint))
    assert reason.startswith(f"cannot load checkpoint: checkpoint {nan_checkpoint / 'model.pt'} "
                             "holds non-finite weights (")
    assert stack.perception.model is model
    stack.solve()
    # `ha perceive` on the same file: one line naming it, non-zero exit
    import imageio.v3 as iio
    import numpy as np

    from ha_lab.cli import main

    iio.imwrite(tmp_path / "in.png", np.zeros((64, 64, 3), np.uint8))
    capsys.readouterr()
    rc = main(["perceive", "--checkpoint", str(nan_checkpoint), "--image",
               str(tmp_path / "in.png"), "--out", str(tmp_path / "out.png"), "--device", "cpu"])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and len(err.splitlines()) == 1 and str(nan_checkpoint / "model.pt") in err
    assert not (tmp_path / "out.png").exists()


def test_a_probe_frame_with_non_finite_slot_states_is_refused(ros, monkeypatch, tmp_path):
    """Finite weights can still give non-finite slot states (an overflow): the probe frame
    catches what the weights check cannot."""
    from ha_perception.api import Perception
    from ha_perception.checkpoint import CheckpointError
    from ha_perception.core.slot_filter import SlotFilter

    real = SlotFilter.encode

    def overflow(self, *args, **kw):
        out = real(self, *args, **kw)
        return out | {"slots": out["slots"] * float("inf")}

    monkeypatch.setattr(SlotFilter, "encode", overflow)
    from ha_perception.api import default_checkpoint

    path = default_checkpoint("block-rearrange")
    with pytest.raises(CheckpointError, match=r"^checkpoint .*model\.pt: a probe frame gives "
                                              r"broken slot states \(entity field z holds "
                                              r"non-finite values\); nothing loaded$"):
        Perception.from_checkpoint(path, "cpu")


def test_image_sizes_are_checked_and_an_accepted_change_encodes_the_goal_again(ros):
    stack = Stack(ros)
    stack.solve()
    p = stack.perception
    assert _refused(p, image_size=10) == ("image_size must be a positive multiple of 4 (or 0), "
                                          "got 10")
    reason = _refused(p, image_size=32)  # the sim sends 64 px: every frame would be refused
    assert reason.startswith("image_size 32 refused: the newest camera frame does not fit it (")
    assert reason.endswith("; set the sim bridge's image_size first")
    stack.solve()
    # accepted changes: the latched goal is encoded again with them, with its own stamp
    goal_stamp = stack.last().goal_stamp_ns
    for side in (-1, 0, 64):  # any square image, the env's own (64), 64
        before = len(stack.goals.msgs)
        assert p.set_parameters([Parameter("image_size", value=side)])[0].successful is True
        ros.wait_for(lambda: len(stack.goals.msgs) > before, what=f"the goal again at {side}")
        assert stamp_ns(stack.goals.msgs[-1]) == goal_stamp
    stack.solve()


def test_planner_entities_must_be_the_stacks_and_the_old_graph_goes_on(ros):
    """The planner refuses rather than follows: it cannot change where the slot states come
    from, and following would hide a stack configured against the user's request."""
    stack = Stack(ros)
    stack.solve()
    # perception's latched entities info says where the slot states come from; on a loaded box
    # it can come after the slot states that solved the episode (the refusal is then the
    # states' misfit, as true but not this test's point)
    ros.wait_for(lambda: stack.planner.session.info is not None, timeout=30,
                 what="the planner to hold perception's entities info")
    policy = stack.planner.session.policy
    reason = _refused(stack.planner, entities="oracle")
    assert reason == "the stack's slot states come from dslate, not oracle; nothing changed"
    assert stack.planner.session.policy is policy and stack.planner.session.source == "dslate"
    stack.solve()


def test_counts_outside_the_envs_limits_are_refused_and_the_old_world_runs_on(ros):
    stack = Stack(ros)
    stack.solve()
    for objects in (64, 16):
        assert _refused(stack.sim, objects=objects) == (
            f"objects: block-rearrange holds 1..15 objects, got {objects}")
    assert _refused(stack.sim, image_size=10) == ("image_size must be a positive multiple of 4 "
                                                  "(or 0), got 10")
    stack.solve()
    assert len(stack.sim.session.info["colors"]) == 4


# ---- issue #40: a reconfiguration re-syncs the stack or is refused before anything changes ------
def _accepted(node, **values) -> None:
    result = node.set_parameters([Parameter(k, value=v) for k, v in values.items()])[0]
    assert result.successful, result.reason


def test_oracle_entities_are_refused_while_perception_serves_slot_states(ros):
    """Two sources on one topic cannot work: the sim bridge refuses, and its revert is a no-op."""
    stack = Stack(ros)
    stack.solve()
    assert _refused(stack.sim, entities="oracle") == (
        "entities oracle refused: perception publishes slot states on ha/entities/current; "
        "stop it first (one source of slot states per stack)")
    _accepted(stack.sim, entities="dslate")
    stack.solve()


@pytest.mark.skipif(not _shipped("block-stack"),
                    reason="no shipped dSLATE checkpoint and graph for block-stack")
def test_perception_and_the_planner_follow_the_sim_bridges_env_and_back(ros):
    """The sim bridge announces its env in each status; perception (shipped checkpoint) and the
    planner (shipped graph) follow it at the reset, and follow it back, refusing no image on the
    way (the frames of the task before are not encoded again)."""
    from ros_harness import Rosout

    log = Rosout(ros)
    stack = Stack(ros)
    stack.solve()
    _accepted(stack.sim, env="block-stack", seed=1)  # a task the shipped block-stack stack solves
    stack.solve()
    assert [node.get_parameter("env").value for node in (stack.perception, stack.planner)] == [
        "block-stack", "block-stack"]
    assert stack.perception.model.meta["env"] == "block-stack"
    _accepted(stack.sim, env="block-rearrange", seed=3)
    stack.solve()
    assert stack.perception.model.meta["env"] == "block-rearrange"
    assert log.count("image refused", node="perception") == 0


def test_a_checkpoint_and_a_graph_set_for_another_env_cannot_follow_and_say_so(ros):
    """Set explicitly, they are not replaced: perception says so in one line and encodes none of
    the new env's frames, the planner refuses on /diagnostics; the revert solves again."""
    from ha_msgs_py.refusals import msg_to_refusals
    from ha_perception.api import default_checkpoint
    from ha_planner.shipped import default_graph_dir

    from ros_harness import Rosout

    log = Rosout(ros)
    checkpoint = str(default_checkpoint("block-rearrange"))
    graph = str(default_graph_dir("block-rearrange", "dslate"))
    stack = Stack(ros, perception={"checkpoint": checkpoint}, planner={"graph": graph})
    refusals = ros.listen(DiagnosticArray, topics.DIAGNOSTICS, qos.DEFAULT)
    stack.solve()
    encoded = len(stack.goals.msgs)
    _accepted(stack.sim, env="tabletop-rearrange")  # 64 px images too: only the env tells
    assert ros.call(Trigger, topics.RESET_SERVICE).success
    stack.episode += 1
    said = (f"perception cannot follow the sim bridge to env tabletop-rearrange: its checkpoint "
            f"{checkpoint} is for block-rearrange; set a checkpoint of tabletop-rearrange, or "
            f"none (the shipped one); its frames are not encoded")
    ros.wait_for(lambda: log.count(said, node="perception") and any(
        msg_to_refusals(m) for m in refusals.msgs), what="both nodes' lines")
    (refusal,) = [r for m in refusals.msgs for r in msg_to_refusals(m)]
    assert refusal == (f"cannot follow the sim bridge to env tabletop-rearrange: {graph} was "
                       f"built for block-rearrange, not tabletop-rearrange")
    assert "\n" not in refusal and len(stack.goals.msgs) == encoded
    assert [n.get_parameter("env").value for n in (stack.perception, stack.planner)] == [
        "block-rearrange", "block-rearrange"]
    _accepted(stack.sim, env="block-rearrange")
    stack.solve()


def test_perception_and_the_planner_refuse_an_env_the_sim_bridge_does_not_run(ros):
    stack = Stack(ros)
    stack.solve()
    for node in (stack.perception, stack.planner):
        assert _refused(node, env="block-stack") == (
            "env block-stack refused: the sim bridge runs block-rearrange (its episode status), "
            "and this node follows it; set the sim bridge's env instead")
    stack.solve()


def test_perception_follows_the_sim_bridges_image_size_and_back(ros):
    from ros_harness import Rosout

    log = Rosout(ros)
    stack = Stack(ros)
    stack.solve()
    _accepted(stack.sim, image_size=32)
    # perception takes the 32 px frames (image_size 0), resized to its model's input; a frame
    # rendered at 32 px is not a 64 px frame resized, and twice on a loaded box (issue 40) that
    # episode ran out of steps with 3 of 4 objects placed: the stack runs, not every task is solved
    stack.solve(at_least=0.5)
    assert stack.sim.session.image.shape == (32, 32, 3)
    _accepted(stack.sim, image_size=0)
    stack.solve()
    assert log.count("image refused", node="perception") == 0


def test_a_slot_count_that_cannot_hold_the_running_task_is_refused(ros):
    stack = Stack(ros)
    stack.solve()
    assert _refused(stack.perception, num_slots=2) == (
        "num_slots 2 refused: the running task's 4 objects and the background need 5 slots; 0 "
        "follows each task")
    _accepted(stack.perception, num_slots=5)
    stack.solve()
