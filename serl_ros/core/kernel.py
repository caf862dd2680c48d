"""The compiled TD3 update (core/td3_kernel.cpp): found, built when missing, or declined with a reason.

``SERL_ROS_TD3_KERNEL`` chooses what ``TD3.update`` runs on a CPU device:

- ``auto`` (the default): the compiled update when it is built or can be built here (a C++ compiler and
  ninja, which requirements.txt installs), else the Python update, with one warning that says why;
- ``cpp``: the compiled update, or an error that says why it cannot be had;
- ``python``: the Python update (core/td3.py), always.

Both give the same numbers to the bit (test_td3_kernel.py); the compiled one is faster (docs/results.md).
CUDA devices always run the Python update (the kernel is not tested there).

The build (torch.utils.cpp_extension, 35–50 s on 2 cores, once) goes to
``$SERL_ROS_KERNEL_DIR`` (scripts/setup.sh sets it to the repository's ``build/serl_ros_kernels``) or
``~/.cache/serl_ros/kernels``, in a folder named by a hash of the source, the
torch version and the Python version, so a changed source or torch gets its own build; a file lock keeps
processes that start together from building twice. ``python -m serl_ros.core.kernel`` builds it ahead
(scripts/setup.sh does) and prints where it is.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from .config import ConfigError

if TYPE_CHECKING:
    import torch

__all__ = ["CHOICES", "choice", "load", "kernel_for"]

CHOICES = ("auto", "cpp", "python")
NAME = "serl_td3_kernel"
SOURCE = Path(__file__).with_name("td3_kernel.cpp")
_log = logging.getLogger("serl_ros.kernel")
_cache: dict[str, object] = {}  # "module" or "error" once decided in this process


def choice() -> str:
    """``SERL_ROS_TD3_KERNEL``, checked (ConfigError; serl-train and every node check it at start, before any
    work). No torch import: the nodes call it while they join the ROS graph."""
    value = os.environ.get("SERL_ROS_TD3_KERNEL", "auto").strip().lower() or "auto"
    if value not in CHOICES:
        raise ConfigError(f"SERL_ROS_TD3_KERNEL={os.environ.get('SERL_ROS_TD3_KERNEL')!r}: must be one of {', '.join(CHOICES)} "
                         "(auto: the compiled TD3 update when it can be built, python: always the Python one)")
    return value


def build_dir() -> Path:
    """Where this source, torch and Python's build lives."""
    import torch

    root = Path(os.environ.get("SERL_ROS_KERNEL_DIR") or Path.home() / ".cache" / "serl_ros" / "kernels")
    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(f"{torch.__version__}|{sys.version}".encode())
    return root / f"{NAME}-{h.hexdigest()[:16]}"


def _import(path: Path):
    loader = importlib.machinery.ExtensionFileLoader(NAME, str(path))
    spec = importlib.util.spec_from_file_location(NAME, str(path), loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def load():
    """The kernel's module, built first if it is not there. Raises RuntimeError with the reason (no source, no
    compiler, no ninja, a failed build) when it cannot be had."""
    if "module" in _cache:
        return _cache["module"]
    if not SOURCE.is_file():
        raise RuntimeError(f"the kernel's source {SOURCE} is missing (a broken install: rebuild the package)")
    out = build_dir()
    so = out / f"{NAME}.so"
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "serl_ros.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released if this process dies, unlike cpp_extension's own baton
        if not so.is_file():
            _build(out)
        try:
            module = _import(so)
        except (ImportError, OSError) as e:
            raise RuntimeError(f"the TD3 kernel {so} does not load ({e}); delete {out} to rebuild it") from None
    _cache["module"] = module
    return module


def _build(out: Path) -> None:
    from torch.utils import cpp_extension  # only when building: its import takes a while
    try:
        cpp_extension.verify_ninja_availability()
    except RuntimeError:
        raise RuntimeError("building the TD3 kernel needs ninja (pip install ninja; requirements.txt has it)") from None
    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        raise RuntimeError(f"building the TD3 kernel needs a C++ compiler ({cxx!r} is not on PATH; install g++ or set CXX)")
    (out / "lock").unlink(missing_ok=True)  # a baton left by a build that was killed (we hold the flock)
    _log.warning("building the TD3 update kernel into %s (once, about 40 s)", out)
    try:
        cpp_extension.load(NAME, [str(SOURCE)], build_directory=str(out), extra_cflags=["-O2"], verbose=False)
    except Exception as e:  # a compiler error: say where the log is
        raise RuntimeError(f"building the TD3 kernel failed in {out} ({type(e).__name__}: {str(e).strip()[-400:]})") from None


def kernel_for(device: torch.device):
    """The module ``TD3.update`` should use on ``device`` under ``SERL_ROS_TD3_KERNEL``, or None for the
    Python update."""
    c = choice()
    if c == "python":
        return None
    if device.type != "cpu":
        if c == "cpp":
            raise ValueError(f"SERL_ROS_TD3_KERNEL=cpp: the compiled TD3 update runs on the CPU only, the agent is on {device}")
        return None
    if "error" in _cache and c == "auto":  # decided already: do not try to build again for every agent
        return None
    try:
        return load()
    except RuntimeError as e:
        if c == "cpp":
            raise RuntimeError(f"SERL_ROS_TD3_KERNEL=cpp: {e}") from None
        if "error" not in _cache:
            _cache["error"] = str(e)
            _log.warning("TD3 runs its Python update (the same numbers, slower): %s", e)
        return None


def main(argv: list[str] | None = None) -> int:
    """``python -m serl_ros.core.kernel``: build the kernel if needed; print where it is."""
    logging.basicConfig(level=logging.WARNING, format="serl_ros: %(message)s")
    try:
        module = load()
    except RuntimeError as e:
        print(f"serl_ros: TD3 kernel not available: {e}", file=sys.stderr)
        return 1
    print(f"serl_ros: TD3 kernel ok ({module.__file__})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
