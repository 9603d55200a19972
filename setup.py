"""ament_python build of imitation_ros: `colcon build` and `pip install` both use this file.

Third-party versions are pinned in requirements.txt only (the optional Ray extra's in
requirements-ray.txt).
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "imitation_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    package_data={f"{PACKAGE}.domain": ["maps/*.map"], f"{PACKAGE}.experiments": ["tuned.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/maps", glob(f"{PACKAGE}/domain/maps/*.map")),
    ],
    install_requires=["setuptools"],
    # `pip install .[ray]`: the experiments' --backend ray (pinned in requirements-ray.txt)
    extras_require={"ray": ["ray"]},
    zip_safe=True,
    maintainer="imitation_ros developers",
    maintainer_email="imitation-ros@example.invalid",
    description="Imitation learning with graphical models (Verma & Rao 2007) as ROS 2 nodes",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "imitation-ros = imitation_ros.cli.main:main",
            "mentor_sim = imitation_ros.ros.nodes.mentor_sim:main",
            "mentor_tracker = imitation_ros.ros.nodes.mentor_tracker:main",
            "observer_agent = imitation_ros.ros.nodes.observer_agent:main",
            "em_learner = imitation_ros.ros.nodes.em_learner:main",
            "em_learner_managed = imitation_ros.ros.nodes.em_learner_managed:main",
            "recorder = imitation_ros.ros.nodes.recorder:main",
            "replayer = imitation_ros.ros.nodes.replayer:main",
            "visualizer = imitation_ros.ros.nodes.visualizer:main",
        ],
    },
)
