from setuptools import find_namespace_packages, setup

package_name = 'ha_lab'

setup(
    name=package_name,
    version="0.1.0",
    # namespace packages: the data folders are packages of files, which setuptools then installs
    # quietly
    packages=find_namespace_packages(include=[package_name, package_name + ".*"]),
    include_package_data=True,
    package_data={package_name: ["data/*", "data/**/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # RViz2 config and Foxglove layout of a running stack or a recording (docs/ROS.md)
        ("share/" + package_name + "/viz", ["viz/ha.rviz", "viz/ha.foxglove.json"]),
        ("share/" + package_name + "/config", ["config/recorder.yaml"]),
    ],
    install_requires=["setuptools", "rosbags", "pyarrow"],
    zip_safe=False,
    maintainer="HA developers",
    maintainer_email="ha@example.org",
    description='The lab: evaluation harness, baselines, results tables and the `ha` CLI with the '
                'stack runner.',
    license="MIT",
    # optional engines (scripts/test.sh installs them, requirements-extras.txt, so that their
    # tests run in CI): ha view's Foxglove WebSocket server, and the executors beyond the local
    # process pool (ha_lab.executors; docs/CLUSTER.md)
    extras_require={"test": ["pytest"], "view": ["foxglove-sdk>=0.30"], "ray": ["ray==2.61.0"],
                    "slurm": ["submitit==1.5.4"]},
    entry_points={
        "console_scripts": [
            'ha = ha_lab.cli:main',
            'record = ha_lab.recorder:main',
        ],
    },
)
