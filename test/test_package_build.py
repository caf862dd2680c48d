"""The package builds with a real `colcon build` and installs what `ros2 run` and the nodes need.

The repository is copied into ``<tmp>/src/serl_ros`` (without .venv, build, install, log, .git) and built
there with the colcon next to this Python (the venv's). Then, with AMENT_PREFIX_PATH pointing at the tmp
install only: the ament index resolves serl_ros, package.xml, config/ and msg_schemas/ are under share/,
every console script of setup.py is an executable in lib/serl_ros that serl_ros.ament finds like
`ros2 run`, and ``serl-train --help`` runs (once serl_ros/train.py exists).
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from serl_ros import __version__
from serl_ros.ament import find_executable

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "serl_ros"
PY_SITE = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"

# Not copied into the tmp workspace: what a build, a run or git leaves in the source tree.
_TOP_LEVEL_SKIP = {".venv", "build", "install", "log", ".git", "runs", ".stamps", ".pytest_cache"}
_ANYWHERE_SKIP = {"__pycache__"}


def _console_scripts() -> list[tuple[str, str]]:
    """(name, "module:function") of every entry of CONSOLE_SCRIPTS in setup.py, read without running it."""
    tree = ast.parse((REPO_ROOT / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "CONSOLE_SCRIPTS" for t in node.targets):
            entries = ast.literal_eval(node.value)
            break
    else:
        raise AssertionError("setup.py has no CONSOLE_SCRIPTS = [...] list")
    pairs = []
    for entry in entries:
        name, _, target = (part.strip() for part in entry.partition("="))
        assert name and target, f"malformed console script {entry!r}"
        pairs.append((name, target))
    return pairs


def _files_under(root: Path) -> list[Path]:
    """Files under ``root`` relative to it, as setup.py installs them (no dot files, no __pycache__)."""
    if not root.is_dir():
        return []
    return sorted(
        p.relative_to(root)
        for p in root.rglob("*")
        if p.is_file() and not any(part.startswith(".") or part == "__pycache__" for part in p.relative_to(root).parts)
    )


def _without(paths: str | None, unwanted) -> str:
    """A PATH-like string without the entries for which ``unwanted(entry)`` is true."""
    return os.pathsep.join(p for p in (paths or "").split(os.pathsep) if p and not unwanted(Path(p)))


def _clean_env() -> dict[str, str]:
    """os.environ without any serl_ros already installed elsewhere (e.g. the repo's own install/)."""
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = _without(
        env.get("AMENT_PREFIX_PATH"),
        lambda p: (p / "share/ament_index/resource_index/packages" / PACKAGE).exists(),
    )
    env["COLCON_PREFIX_PATH"] = _without(
        env.get("COLCON_PREFIX_PATH"),
        lambda p: (p / PACKAGE).exists() or (p / "share/colcon-core/packages" / PACKAGE).exists(),
    )
    env["PYTHONPATH"] = _without(env.get("PYTHONPATH"), lambda p: (p / PACKAGE / "__init__.py").exists())
    for key in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH"):
        if not env[key]:
            del env[key]
    return env


def _colcon() -> str:
    """The colcon of this Python's environment (the venv's), else the one on PATH."""
    beside = Path(sys.executable).parent / "colcon"
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which("colcon")
    if not found:
        pytest.fail("colcon is not installed: it comes from requirements.txt (colcon-common-extensions)")
    return found


class Workspace:
    def __init__(self, root: Path):
        self.root = root
        self.src = root / "src" / PACKAGE
        self.install = root / "install"
        self.prefix = self.install / PACKAGE
        self.share = self.prefix / "share" / PACKAGE
        self.lib = self.prefix / "lib" / PACKAGE
        self.site_packages = self.prefix / PY_SITE

    def env(self) -> dict[str, str]:
        """The environment `source install/setup.bash` gives: this install first, nothing else of serl_ros."""
        env = _clean_env()
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(self.prefix), env.get("AMENT_PREFIX_PATH")]))
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(self.site_packages), env.get("PYTHONPATH")]))
        return env


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    ws = Workspace(tmp_path_factory.mktemp("colcon_ws"))

    def ignore(folder: str, names: list[str]) -> set[str]:
        skipped = {n for n in names if n in _ANYWHERE_SKIP or n.endswith((".pyc", ".egg-info"))}
        if Path(folder).resolve() == REPO_ROOT:
            skipped |= _TOP_LEVEL_SKIP & set(names)
        return skipped

    shutil.copytree(REPO_ROOT, ws.src, ignore=ignore, symlinks=True)
    # Exercise the data_files globs even while the real folders are still empty (only in the copy).
    for folder in ("config", "msg_schemas"):
        if not _files_under(REPO_ROOT / folder):
            (ws.src / folder / "nested").mkdir(parents=True, exist_ok=True)
            (ws.src / folder / "_build_probe.yaml").write_text("probe: true\n")
            (ws.src / folder / "nested" / "_build_probe.yaml").write_text("probe: nested\n")

    env = _clean_env()
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # byte-compile, as scripts/setup.sh does
    cmd = [
        _colcon(), "--log-base", str(ws.root / "log"), "build",
        "--base-paths", str(ws.root / "src"),
        "--build-base", str(ws.root / "build"),
        "--install-base", str(ws.install),
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ws.root, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"colcon build failed:\n{proc.stdout}\n{proc.stderr}"
    assert "Summary: 1 package finished" in proc.stdout, proc.stdout
    return ws


@pytest.fixture
def ament_env(workspace: Workspace, monkeypatch: pytest.MonkeyPatch) -> Workspace:
    """This process's AMENT_PREFIX_PATH set to the tmp install (plus non-serl_ros prefixes)."""
    monkeypatch.setenv("AMENT_PREFIX_PATH", workspace.env()["AMENT_PREFIX_PATH"])
    return workspace


def test_versions_agree():
    xml_version = ET.parse(REPO_ROOT / "package.xml").getroot().findtext("version")
    setup_version = re.search(r'^VERSION = "([^"]+)"', (REPO_ROOT / "setup.py").read_text(), re.M).group(1)
    assert xml_version == setup_version == __version__


def test_ament_index_resolves_package(ament_env: Workspace):
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert Path(get_package_prefix(PACKAGE)) == ament_env.prefix
    assert Path(get_package_share_directory(PACKAGE)) == ament_env.share
    assert (ament_env.prefix / "share/ament_index/resource_index/packages" / PACKAGE).is_file()


def test_package_xml_installed(workspace: Workspace):
    installed = workspace.share / "package.xml"
    assert installed.is_file()
    assert installed.read_text() == (REPO_ROOT / "package.xml").read_text()
    assert ET.parse(installed).getroot().findtext("name") == PACKAGE


@pytest.mark.parametrize("folder", ["config", "msg_schemas"])
def test_data_folder_installed(workspace: Workspace, folder: str):
    sources = _files_under(workspace.src / folder)
    assert sources, f"nothing to check in {folder}/"
    for rel in sources:
        installed = workspace.share / folder / rel
        assert installed.is_file(), f"{folder}/{rel} is not installed under share/{PACKAGE}/{folder}"
        assert installed.read_bytes() == (workspace.src / folder / rel).read_bytes()


def test_python_package_installed(workspace: Workspace):
    assert (workspace.site_packages / PACKAGE / "__init__.py").is_file()
    assert (workspace.site_packages / PACKAGE / "ament.py").is_file()
    # the compiled TD3 update is built from its installed source (core/kernel.py)
    kernel_src = workspace.site_packages / PACKAGE / "core" / "td3_kernel.cpp"
    assert kernel_src.read_bytes() == (workspace.src / PACKAGE / "core" / "td3_kernel.cpp").read_bytes()
    assert not (workspace.site_packages / "test").exists(), "the test folder must not be installed as a package"


@pytest.mark.parametrize("name,target", _console_scripts())
def test_console_script_installed_and_found(ament_env: Workspace, name: str, target: str):
    exe = ament_env.lib / name
    assert exe.is_file() and os.access(exe, os.X_OK), f"{name} is not an executable in lib/{PACKAGE}"
    assert find_executable(PACKAGE, name) == exe
    entry_points = next(ament_env.site_packages.glob(f"{PACKAGE}-*.egg-info")) / "entry_points.txt"
    assert re.search(rf"^{re.escape(name)}\s*=\s*{re.escape(target)}\s*$", entry_points.read_text(), re.M)


def test_serl_train_help_runs(workspace: Workspace):
    if not (REPO_ROOT / "serl_ros" / "train.py").exists():
        pytest.skip("serl_ros/train.py does not exist yet")
    exe = workspace.lib / "serl-train"
    proc = subprocess.run(
        [str(exe), "--help"], cwd=workspace.root, env=workspace.env(), capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, f"serl-train --help exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
