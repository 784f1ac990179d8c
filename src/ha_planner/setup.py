from setuptools import find_namespace_packages, setup

package_name = 'ha_planner'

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
        # the node's defaults, a --params-file (tests/integration/test_node_config_files.py)
        ("share/" + package_name + "/config", ["config/planner.yaml"]),
    ],
    # numpy and scipy only: no torch, PyBullet or MuJoCo (a robot running the planner alone needs
    # none)
    install_requires=["setuptools", "numpy", "scipy"],
    zip_safe=False,
    maintainer="HA developers",
    maintainer_email="ha@example.org",
    description='Hierarchical Abstraction: the transition graph (Alg. 1), control (Alg. 2) and '
                'the planner node.',
    license="MIT",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            'planner = ha_planner.node:main',
        ],
    },
)
