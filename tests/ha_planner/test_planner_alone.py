"""The planner package runs without torch, the simulators, perception or the lab.

A robot that runs the planner node alone installs ``ha_planner`` and ``ha_msgs_py`` (numpy, scipy,
rclpy): this runs the node in a process where importing any of the others fails, on slot states
recorded beforehand from an oracle episode, and asks it for an action.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ha_sim_bridge.envs import make_env
from ha_sim_bridge.oracle import current_entities, goal_entities

pytestmark = pytest.mark.timeout(180)
TESTS = Path(__file__).resolve().parents[1]
BLOCKED = ("torch", "pybullet", "mujoco", "ha_perception", "ha_sim_bridge", "ha_lab")

# Runs in the child: refuse every blocked import, then drive the planner node through ROS.
CHILD = r'''
import importlib.abc, json, sys
BLOCKED = tuple(sys.argv[3].split(","))

class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is not installed on this robot")
        return None

sys.meta_path.insert(0, Refuse())
sys.path.insert(0, sys.argv[2])
import numpy as np
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from ha_msgs_py import qos, topics
from ha_msgs_py.codecs import entities_to_msg
from ha_msgs_py.entities import Entities
from ha_planner.node import PlannerNode
from ha_planner.shipped import default_graph_dir
from ros_harness import RosHarness

rec = np.load(sys.argv[1])
with RosHarness() as ros:
    params = [Parameter("env", value="block-rearrange"), Parameter("entities", value="oracle"),
              Parameter("graph", value=str(default_graph_dir("block-rearrange", "oracle")))]
    ros.add(PlannerNode(context=ros.context, parameter_overrides=params))
    current = ros.probe.create_publisher(PointCloud2, topics.CURRENT_ENTITIES, qos.LATCHED)
    goal = ros.probe.create_publisher(PointCloud2, topics.GOAL_ENTITIES, qos.LATCHED)
    ros.wait_for(lambda: current.get_subscription_count() and goal.get_subscription_count())
    goal.publish(entities_to_msg(Entities(rec["goal_z"], rec["goal_s"], rec["goal_attn"]), 10))
    current.publish(entities_to_msg(Entities(rec["z"], rec["s"], rec["attn"]), 20))
    answer = ros.call_until(Trigger, topics.SELECT_ACTION_SERVICE, lambda a: a.success)
loaded = sorted({m.split(".")[0] for m in sys.modules} & set(BLOCKED))
print(json.dumps({"answer": answer.message, "loaded": loaded}))
'''


def test_the_planner_node_answers_on_recorded_slot_states_with_none_of_the_rest_installed(
    tmp_path):
    from ha_msgs_py.codecs import action_from_json

    env = make_env("block-rearrange", num_objects=4)
    _, info = env.reset(seed=5)
    env.close()
    cur, gol = current_entities(info), goal_entities(info)
    recorded = tmp_path / "entities.npz"
    np.savez(recorded, z=cur.z, s=cur.s, attn=cur.attn, goal_z=gol.z, goal_s=gol.s,
             goal_attn=gol.attn)
    done = subprocess.run([sys.executable, "-c", CHILD, str(recorded), str(TESTS),
                           ",".join(BLOCKED)],
                          capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["loaded"] == []
    action, body = action_from_json(out["answer"])
    assert (body["observation_stamp_ns"], body["goal_stamp_ns"]) == (20, 10)
    picked = np.linalg.norm(info["positions"][:, :2] - action[:2], axis=1)
    assert picked.min() < info["pick_threshold"]  # it picks a block


def test_the_child_really_refuses_the_blocked_packages(tmp_path):
    probe = CHILD.split("sys.path.insert")[0] + "import torch\n"
    done = subprocess.run([sys.executable, "-c", probe, "x", str(TESTS), ",".join(BLOCKED)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "torch is not installed on this robot" in done.stderr
