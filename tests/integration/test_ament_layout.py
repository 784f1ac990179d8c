"""colcon builds the five packages into an ament layout that ``ros2 run`` resolves.

ros2run resolves ``ros2 run <pkg> <exe>`` as ament_index_python.get_package_prefix(pkg) followed by
an executable file under ``<prefix>/lib/<pkg>/``; this test does the same against a fresh colcon
install in a temporary directory (the build itself takes about 10 s on 2 cores).
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ros_harness import sigint_default

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
EXECUTABLES = {"ha_sim_bridge": ["sim_bridge", "submit_goal"], "ha_perception": ["perception"],
               "ha_planner": ["planner"], "ha_lab": ["ha", "record"], "ha_msgs_py": []}

pytestmark = pytest.mark.timeout(300)


def test_every_package_xml_is_well_formed_format_3_ament_python():
    """colcon treats a package.xml it cannot parse as a plain Python package: not in the ament
    index."""
    import xml.etree.ElementTree as ET

    found = sorted(p.parent.name for p in (ROOT / "src").glob("*/package.xml"))
    assert found == sorted(EXECUTABLES)
    for pkg in EXECUTABLES:
        root = ET.parse(ROOT / "src" / pkg / "package.xml").getroot()  # raises on malformed XML
        assert root.tag == "package" and root.get("format") == "3", pkg
        assert root.findtext("name") == pkg
        assert root.findtext("export/build_type") == "ament_python", pkg


def _colcon() -> Path:
    colcon = VENV_BIN / "colcon"
    assert colcon.exists(), ("colcon is not installed in this venv (requirements.txt pins "
                             "colcon-common-extensions)")
    return colcon


def test_colcon_finds_the_five_packages_in_ros2_ws_with_no_flags():
    done = subprocess.run([str(_colcon()), "list"], cwd=ROOT / "ros2_ws", capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    listed = {line.split()[0]: line.split()[-1] for line in done.stdout.splitlines()
              if line.strip()}
    assert listed == {pkg: "(ros.ament_python)" for pkg in EXECUTABLES}


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    colcon = _colcon()
    tmp = tmp_path_factory.mktemp("ros2_ws")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PATH=f"{VENV_BIN}:{os.environ['PATH']}")
    cmd = [str(colcon), "--log-base", str(tmp / "log"), "build", "--base-paths", str(ROOT / "src"),
           "--build-base", str(tmp / "build"), "--install-base", str(tmp / "install")]
    done = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=280)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return tmp / "install"


def test_ros2_run_resolution(install, monkeypatch):
    from ament_index_python.packages import (
        get_package_prefix,
        get_package_share_directory,
        get_packages_with_prefixes,
    )

    prefixes = [str(install / pkg) for pkg in EXECUTABLES]
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join(prefixes))
    assert set(EXECUTABLES) <= set(get_packages_with_prefixes())  # what `ros2 pkg list` prints
    for pkg, exes in EXECUTABLES.items():
        prefix = Path(get_package_prefix(pkg))
        assert prefix == install / pkg
        assert (Path(get_package_share_directory(pkg)) / "package.xml").is_file()
        found = sorted(p.name for p in (prefix / "lib" / pkg).glob("*")) if exes else []
        assert sorted(exes) == found, f"{pkg}: lib/{pkg}/ holds {found}"
        for exe in exes:
            assert os.access(prefix / "lib" / pkg / exe, os.X_OK)
    # each node's defaults as a --params-file in its share dir
    for pkg, node in (("ha_sim_bridge", "sim_bridge"), ("ha_perception", "perception"),
                      ("ha_planner", "planner")):
        shared = Path(get_package_share_directory(pkg)) / "config" / f"{node}.yaml"
        assert shared.read_text() == (ROOT / "src" / pkg / "config" / f"{node}.yaml").read_text()


def test_ros2_run_finds_submit_goal_and_the_nodes_answer_help(install):
    site = [str(p) for p in install.glob("*/lib/python*/site-packages")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(site + [os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([str(install / "ha_sim_bridge/lib/ha_sim_bridge/submit_goal"), "--help"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "usage: " in done.stdout and "GOAL" in done.stdout.upper()
    for pkg, exe in (("ha_planner", "planner"), ("ha_sim_bridge", "sim_bridge")):
        done = subprocess.run([str(install / pkg / "lib" / pkg / exe), "--help"], env=env,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr[-2000:]
        assert done.stdout.startswith(f"usage: ros2 run {pkg} {exe} [--help]")


def test_installed_entry_point_runs_and_data_is_installed(install):
    """The installed ``ha`` starts from the install's own site-packages; shipped data files
    travel."""
    site = [str(p) for p in install.glob("*/lib/python*/site-packages")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(site))
    done = subprocess.run([str(install / "ha_lab/lib/ha_lab/ha"), "--help"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "usage: ha" in done.stdout, done.stderr[-2000:]
    for pkg in EXECUTABLES:
        data = ROOT / "src" / pkg / pkg / "data"
        for f in (p for p in data.rglob("*") if p.is_file()) if data.is_dir() else ():
            rel = f.relative_to(ROOT / "src" / pkg)
            assert list(install.glob(f"{pkg}/lib/python*/site-packages/{rel}")), (f"{rel} is not "
                                                                                  f"installed")


def test_the_viewer_configs_are_installed_in_the_share_dir(install, monkeypatch):
    from ament_index_python.packages import get_package_share_directory

    monkeypatch.setenv("AMENT_PREFIX_PATH", str(install / "ha_lab"))
    share = Path(get_package_share_directory("ha_lab")) / "viz"
    for name in ("ha.rviz", "ha.foxglove.json"):
        assert (share / name).read_bytes() == (ROOT / "src/ha_lab/viz" / name).read_bytes()


def test_the_installed_recorder_writes_a_bag_until_ctrl_c(install, tmp_path):
    """``ros2 run ha_lab record``: starts, records, and on SIGINT finishes the bag."""
    import select
    import signal

    site = [str(p) for p in install.glob("*/lib/python*/site-packages")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(site),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bag = tmp_path / "bag"
    proc = subprocess.Popen([str(install / "ha_lab/lib/ha_lab/record"), "--ros-args", "-p",
                             f"bag:={bag}"], env=env, stderr=subprocess.PIPE, text=True,
                            preexec_fn=sigint_default)
    try:
        seen = ""
        while "recording" not in seen:
            ready, _, _ = select.select([proc.stderr], [], [], 60)
            assert ready and proc.poll() is None, f"the recorder did not start: {seen}"
            seen += proc.stderr.readline()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
        rest = proc.stderr.read()  # the bag's last line, and nothing rcl says of a dead context
        assert "messages" in rest and "Failed" not in rest and "Traceback" not in rest, rest
    finally:
        if proc.poll() is None:
            proc.kill()
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
