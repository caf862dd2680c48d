"""Find and start a package's executables exactly the way ``ros2 run`` does, without the ros2 CLI.

``ros2 run PKG EXE ARGS...`` resolves ``PKG`` in the ament index (``get_package_prefix``, searching the
prefixes in ``AMENT_PREFIX_PATH``, which ``install/setup.bash`` sets), takes the one executable file named
``EXE`` anywhere under ``<prefix>/lib/PKG`` (folders starting with ``.`` skipped) and runs it with ARGS.
The ros2 CLI is not on PyPI, so the project's scripts and tests use this module instead.

This module never imports rclpy. Command line (what ``scripts/ros2run`` calls)::

    python -m serl_ros.ament PKG EXE [ARGS...]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Sequence

__all__ = [
    "AmentLookupError",
    "PackageNotFound",
    "ExecutableNotFound",
    "MultipleExecutables",
    "package_prefix",
    "list_executables",
    "find_executable",
    "ros2_run_argv",
    "main",
]

_BUILD_HINT = (
    "build it with `colcon build` (this repository: ./scripts/setup.sh) and source the workspace's "
    "install/setup.bash so that AMENT_PREFIX_PATH lists it"
)


class AmentLookupError(LookupError):
    """A package or one of its executables cannot be found the way ``ros2 run`` would find it."""


class PackageNotFound(AmentLookupError):
    """The package is in no prefix of AMENT_PREFIX_PATH."""


class ExecutableNotFound(AmentLookupError):
    """The package exists but has no executable of that name in ``<prefix>/lib/<package>``."""


class MultipleExecutables(AmentLookupError):
    """More than one executable of that name under ``<prefix>/lib/<package>`` (``ros2 run`` refuses too)."""


def package_prefix(package: str) -> Path:
    """The install prefix of ``package`` from the ament index (``ament_index_python.get_package_prefix``)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        return Path(get_package_prefix(package))
    except PackageNotFoundError:
        searched = os.environ.get("AMENT_PREFIX_PATH", "")
        raise PackageNotFound(
            f"package '{package}' not found in the ament index (AMENT_PREFIX_PATH={searched!r}): "
            f"{_BUILD_HINT}"
        ) from None
    except OSError:  # ament_index_python raises EnvironmentError when AMENT_PREFIX_PATH is unset or empty
        raise PackageNotFound(
            f"package '{package}' not found: AMENT_PREFIX_PATH is not set or empty; {_BUILD_HINT}"
        ) from None
    except ValueError as exc:  # an invalid package name (e.g. one with a path separator)
        raise PackageNotFound(f"invalid package name {package!r}: {exc}") from None


def list_executables(package: str) -> list[Path]:
    """Every executable file under ``<prefix>/lib/<package>``, in the order ``ros2 run`` walks them."""
    base = package_prefix(package) / "lib" / package
    found: list[Path] = []
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for filename in sorted(filenames):
            path = Path(dirpath) / filename
            if path.is_file() and os.access(path, os.X_OK):
                found.append(path)
    return found


def find_executable(package: str, executable: str) -> Path:
    """The single executable named ``executable`` of ``package``, as ``ros2 run package executable`` picks it.

    Raises :class:`PackageNotFound`, :class:`ExecutableNotFound` (listing the executables that exist) or
    :class:`MultipleExecutables`.
    """
    executables = list_executables(package)
    matches = [path for path in executables if path.name == executable]
    if len(matches) == 1:
        return matches[0]
    if matches:
        listed = ", ".join(str(p) for p in matches)
        raise MultipleExecutables(f"package '{package}' has several executables named '{executable}': {listed}")
    base = package_prefix(package) / "lib" / package
    if executables:
        names = ", ".join(sorted({p.name for p in executables}))
        hint = f"it has: {names}"
    else:
        hint = f"it has none in {base}"
    raise ExecutableNotFound(
        f"no executable '{executable}' in package '{package}' ({hint}); if it was added recently, rebuild "
        f"with `colcon build` (this repository: ./scripts/setup.sh)"
    )


def ros2_run_argv(package: str, executable: str, args: Sequence[str] = ()) -> list[str]:
    """The argv that ``ros2 run package executable *args`` executes."""
    return [str(find_executable(package, executable)), *map(str, args)]


def main(argv: Sequence[str] | None = None) -> int:
    """``ros2 run``: replace this process by ``PKG``'s executable ``EXE`` with the remaining arguments."""
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = (
        "usage: ros2run PACKAGE EXECUTABLE [ARGS...]\n"
        "Runs PACKAGE's EXECUTABLE the way `ros2 run` does: the package's prefix from the ament index\n"
        "(AMENT_PREFIX_PATH), then the one executable of that name in <prefix>/lib/PACKAGE."
    )
    if argv[:1] in (["-h"], ["--help"]):
        print(usage)
        return 0
    if len(argv) < 2:
        print(usage, file=sys.stderr)
        return 2
    package, executable, *rest = argv
    try:
        cmd = ros2_run_argv(package, executable, rest)
    except AmentLookupError as exc:
        print(f"ros2run: {exc}", file=sys.stderr)
        return 1
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(cmd[0], cmd)  # like ros2 run: same environment, the executable's own shebang
    return 127  # not reached


if __name__ == "__main__":
    sys.exit(main())
