"""The block envs' PyBullet scene closes once, whoever closes it, and a scene nobody closed is
closed at interpreter exit while pybullet still works (issue 40: the test run ended with a
``BulletClient.__del__`` traceback, from the envs ``ha eval --workers 1`` keeps in its in-process
worker, ``ha_lab.eval.harness._WORKER``, until the interpreter tears its modules down)."""
import subprocess
import sys

from ha_sim_bridge.envs import make_env


def test_closing_a_scene_twice_does_nothing():
    env = make_env("block-rearrange", num_objects=2)
    env.reset(seed=0)
    env.close()
    env.close()
    env.unwrapped.scene.close()


def test_a_scene_left_open_until_the_modules_are_torn_down_exits_quietly():
    """Held by a module torn down late (as the harness's worker dict is), a scene used to be
    finalised after pybullet's own module: ``'NoneType' object has no attribute 'getpid'``."""
    code = ("import collections\n"
            "from ha_sim_bridge.envs import make_env\n"
            "collections._kept = [make_env(name, num_objects=2)\n"
            "                     for name in ('block-rearrange', 'block-stack')]\n"
            "collections._kept[1].close()  # one closed, one left open\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert "Exception ignored" not in done.stderr
