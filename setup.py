"""Build script of the serl_ros ament_python package (built with `colcon build`).

Console scripts are installed into ``lib/serl_ros`` (see setup.cfg), where ``ros2 run serl_ros <exe>``
and ``scripts/ros2run`` look for them. Add every executable to CONSOLE_SCRIPTS below.
"""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE_NAME = "serl_ros"
VERSION = "0.1.0"  # keep in step with package.xml and serl_ros/__init__.py

# Every executable of the package: "name = module:function". `ros2 run serl_ros <name>` runs it.
CONSOLE_SCRIPTS = [
    "serl-train = serl_ros.train:main",
    "serl-suite = serl_ros.suite:main",
    "coordinator = serl_ros.nodes.coordinator:main",
    "rollout_worker = serl_ros.nodes.launch:rollout_worker",
    "evolution = serl_ros.nodes.launch:evolution",
    "experience_filter = serl_ros.nodes.launch:experience_filter",
    "learner = serl_ros.nodes.launch:learner",
    "serl-memg-eval = serl_ros.memg_eval:main",
]

HERE = Path(__file__).resolve().parent


def _tree_data_files(folder: str, share_folder: str) -> list[tuple[str, list[str]]]:
    """(install dir, [files]) for every file under ``folder``, keeping its sub-folders.

    Globbed when setup.py runs, so files added to the folder are picked up by the next build.
    Paths are relative to this file, as setuptools wants them.
    """
    root = HERE / folder
    groups: dict[str, list[str]] = {}
    if root.is_dir():
        for path in sorted(root.rglob("*")):
            rel = path.relative_to(HERE)
            if not path.is_file() or any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
                continue
            target = "/".join(["share", PACKAGE_NAME, share_folder, *path.parent.relative_to(root).parts])
            groups.setdefault(target, []).append(rel.as_posix())
    return sorted(groups.items())


setup(
    name=PACKAGE_NAME,
    version=VERSION,
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={"serl_ros.core": ["td3_kernel.cpp"]},  # the compiled TD3 update's source (core/kernel.py)
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE_NAME}"]),
        (f"share/{PACKAGE_NAME}", ["package.xml"]),
        *_tree_data_files("config", "config"),
        *_tree_data_files("msg_schemas", "msg_schemas"),
    ],
    # Python dependencies are pinned in requirements.txt and installed with pip, not by setuptools.
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="serl_ros maintainers",
    maintainer_email="serl_ros@example.com",
    description="SERL-OS-EF evolutionary reinforcement learning as a ROS 2 (Jazzy) system",
    license="Apache-2.0",
    # `tests_require` was removed in setuptools 72 (it only warns "Unknown distribution option"); the
    # test dependency is declared as an extra instead, and as <test_depend> in package.xml.
    extras_require={"test": ["pytest"]},
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
