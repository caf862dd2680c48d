#!/usr/bin/env bash
# serl_ros environment: source it (`. scripts/setup.sh`) to get a shell that can run and test the package,
# or execute it (`./scripts/setup.sh`) just to prepare the venv and the build. Idempotent, and fast once
# everything is in place; works from any directory.
#
# Steps (one line of output each; SERL_ROS_QUIET=1 silences them, errors are always shown):
#   1. venv:   .venv with Python 3.11 (the ROS 2 Jazzy wheels on PyPI are cp311 only), created if missing;
#              .venv/COLCON_IGNORE so colcon never crawls into it.
#   2. pip:    `pip install -r requirements.txt`, only when requirements.txt changed since the last
#              successful install (its sha256 is kept in .venv/.serl_ros_requirements.sha256).
#   3. build:  `colcon build` (plain: --symlink-install breaks with setuptools >= 80) of this repository as
#              the package, into build/ install/ log/ at the repository root; skipped when nothing under
#              serl_ros/ config/ msg_schemas/ resource/ nor setup.py setup.cfg package.xml changed (the
#              hash is kept in install/.serl_ros_build.sha256). A rebuild starts from a clean
#              build/serl_ros and install/serl_ros, so deleted files do not linger in install/.
#   4. kernel: the compiled TD3 update (serl_ros/core/kernel.py, `python -m serl_ros.core.kernel`), built
#              into build/serl_ros_kernels (SERL_ROS_KERNEL_DIR, exported for the caller; set it to build
#              elsewhere) when its source or the requirements changed or the built file is gone (35-50 s,
#              once); skipped with SERL_ROS_TD3_KERNEL=python.
#              A machine without a C++ compiler gets a warning, not an error: TD3 then runs its Python
#              update (the same numbers, 8–15 % slower per update).
#   5. env:    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless already set (going multi-machine is an
#              explicit choice: SUBNET plus one ROS_DOMAIN_ID), ROS_LOG_DIR=<repo>/log/ros unless set,
#              the venv's bin first on PATH, install/setup.bash sourced (AMENT_PREFIX_PATH, PYTHONPATH),
#              and the venv appended to AMENT_PREFIX_PATH so its ROS packages are in the ament index.
# Logs of pip and colcon: log/serl_ros_setup/.

_serl_ros_say() { if [[ "${SERL_ROS_QUIET:-0}" != 1 ]]; then echo "serl_ros: $*"; fi; }
_serl_ros_err() { echo "serl_ros: ERROR: $*" >&2; }

_serl_ros_is_py311() {  # $1: a python executable; -S -I: no site (no ROS re-exec), so this takes ~10 ms
  "$1" -S -I -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' >/dev/null 2>&1
}

_serl_ros_build_hash() {  # hash of everything the build depends on, plus where and with what it builds
  local repo="$1" venv="$2" req_sha="$3"
  (
    cd "$repo" || exit 1
    printf 'repo=%s\npython=%s\nrequirements=%s\n' "$repo" "$venv/bin/python" "$req_sha"
    local dirs=() d
    for d in serl_ros config msg_schemas resource; do
      if [[ -d "$d" ]]; then dirs+=("$d"); fi
    done
    {
      if ((${#dirs[@]})); then
        find "${dirs[@]}" -type f ! -name '*.pyc' ! -path '*/__pycache__/*' -print0
      fi
      for d in setup.py setup.cfg package.xml; do
        if [[ -f "$d" ]]; then printf '%s\0' "$d"; fi
      done
    } | LC_ALL=C sort -z | xargs -0 -r sha256sum --
  ) | sha256sum | cut -d' ' -f1
}

# Steps 1-4, in a subshell holding a lock so that concurrent setups do not build over each other.
_serl_ros_prepare() {
  local repo="$1" venv="$2"
  local logdir="$repo/log/serl_ros_setup"
  mkdir -p "$logdir" || return 1

  # 1. venv
  if [[ -x "$venv/bin/python" ]] && _serl_ros_is_py311 "$venv/bin/python"; then
    _serl_ros_say "venv ok ($venv)"
  else
    if [[ -e "$venv/bin/python" ]]; then
      _serl_ros_err "$venv exists but its python is not a working Python 3.11; remove $venv and rerun"
      return 1
    fi
    local py="" cand
    for cand in python3.11 python3; do
      if command -v "$cand" >/dev/null 2>&1 && _serl_ros_is_py311 "$cand"; then py="$(command -v "$cand")"; break; fi
    done
    if [[ -z "$py" ]]; then
      _serl_ros_err "Python 3.11 is required (neither python3.11 nor python3 is 3.11): the ROS 2 Jazzy wheels on PyPI (ros-jazzy-rclpy, ...) are built for cp311 only"
      return 1
    fi
    if ! "$py" -m venv "$venv" >"$logdir/venv.log" 2>&1; then
      _serl_ros_err "could not create $venv with $py (see $logdir/venv.log):"
      tail -n 20 "$logdir/venv.log" >&2
      return 1
    fi
    _serl_ros_say "venv created ($venv, $("$venv/bin/python" -S -I -c 'import platform; print(platform.python_version())'))"
  fi
  touch "$venv/COLCON_IGNORE" || return 1

  # 2. requirements
  local req="$repo/requirements.txt" req_stamp="$venv/.serl_ros_requirements.sha256" req_sha
  req_sha="$(sha256sum "$req" | cut -d' ' -f1)" || { _serl_ros_err "cannot read $req"; return 1; }
  if [[ -f "$req_stamp" && "$(cat "$req_stamp")" == "$req_sha" ]]; then
    _serl_ros_say "requirements ok (cached)"
  else
    local t0=$SECONDS
    rm -f "$req_stamp"
    if ! "$venv/bin/python" -m pip install -r "$req" >"$logdir/pip.log" 2>&1; then
      _serl_ros_err "pip install -r requirements.txt failed (full log: $logdir/pip.log):"
      tail -n 30 "$logdir/pip.log" >&2
      return 1
    fi
    echo "$req_sha" >"$req_stamp"
    _serl_ros_say "requirements installed ($((SECONDS - t0)) s)"
  fi

  # 3. colcon build
  local build_stamp="$repo/install/.serl_ros_build.sha256" build_sha
  build_sha="$(_serl_ros_build_hash "$repo" "$venv" "$req_sha")" || return 1
  if [[ -f "$build_stamp" && "$(cat "$build_stamp")" == "$build_sha" \
        && -f "$repo/install/setup.bash" && -f "$repo/install/serl_ros/share/serl_ros/package.xml" ]]; then
    _serl_ros_say "build ok (cached)"
  else
    local t0=$SECONDS
    rm -f "$build_stamp"
    rm -rf "$repo/build/serl_ros" "$repo/install/serl_ros"
    # PYTHONDONTWRITEBYTECODE off: byte-compile the installed modules (and no "byte-compiling is
    # disabled" warnings). Run from the repo so colcon's relative output is stable.
    if ! (cd "$repo" && env -u PYTHONDONTWRITEBYTECODE "$venv/bin/colcon" --log-base "$repo/log" build \
            --base-paths "$repo" --build-base "$repo/build" --install-base "$repo/install" \
            >"$logdir/colcon.log" 2>&1); then
      _serl_ros_err "colcon build failed (full log: $logdir/colcon.log, colcon's own: $repo/log/latest_build):"
      tail -n 40 "$logdir/colcon.log" >&2
      return 1
    fi
    echo "$build_sha" >"$build_stamp"
    local note=""
    if [[ -s "$repo/log/latest_build/serl_ros/stderr.log" ]]; then
      note=", with warnings: see $repo/log/latest_build/serl_ros/stderr.log"
    fi
    _serl_ros_say "build ok ($((SECONDS - t0)) s$note)"
  fi

  # 4. the compiled TD3 update
  if [[ "${SERL_ROS_TD3_KERNEL:-auto}" == python ]]; then
    _serl_ros_say "kernel skipped (SERL_ROS_TD3_KERNEL=python)"
    return 0
  fi
  local kern_stamp="$repo/install/.serl_ros_kernel" kern_sha kern_so
  kern_sha="$({ cat "$repo/serl_ros/core/td3_kernel.cpp" "$repo/serl_ros/core/kernel.py"; echo "$req_sha $SERL_ROS_KERNEL_DIR"; } \
              | sha256sum | cut -d' ' -f1)" || return 1
  kern_so="$(sed -n 2p "$kern_stamp" 2>/dev/null)"
  if [[ -f "$kern_stamp" && "$(head -n 1 "$kern_stamp")" == "$kern_sha" && -n "$kern_so" && -f "$kern_so" ]]; then
    _serl_ros_say "kernel ok (cached)"
  else
    local t0=$SECONDS
    rm -f "$kern_stamp"
    if (cd "$repo" && "$venv/bin/python" -m serl_ros.core.kernel >"$logdir/kernel.log" 2>&1); then
      kern_so="$(sed -n 's/^serl_ros: TD3 kernel ok (\(.*\))$/\1/p' "$logdir/kernel.log")"
      printf '%s\n%s\n' "$kern_sha" "$kern_so" >"$kern_stamp"
      _serl_ros_say "kernel ok ($((SECONDS - t0)) s)"
    else
      echo "serl_ros: WARNING: the compiled TD3 update could not be built, so TD3 runs its Python update (the same numbers, slower): $(tail -n 1 "$logdir/kernel.log")" >&2
    fi
  fi
}

_serl_ros_main() {
  local repo venv
  repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)" || return 1
  venv="$repo/.venv"

  mkdir -p "$repo/log" || return 1
  # the compiled TD3 update's builds (serl_ros/core/kernel.py) live beside build/ unless the caller says where
  export SERL_ROS_KERNEL_DIR="${SERL_ROS_KERNEL_DIR:-$repo/build/serl_ros_kernels}"
  if command -v flock >/dev/null 2>&1; then
    (flock 9 || exit 1; _serl_ros_prepare "$repo" "$venv") 9>"$repo/log/.serl_ros_setup.lock" || return 1
  else
    (_serl_ros_prepare "$repo" "$venv") || return 1
  fi

  # 4. environment for the caller
  export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
  export ROS_LOG_DIR="${ROS_LOG_DIR:-$repo/log/ros}"
  export VIRTUAL_ENV="$venv"
  # colcon's setup.bash reads unset variables: relax `set -u` while sourcing it, then restore it.
  local had_u=0
  case $- in *u*) had_u=1; set +u ;; esac
  # shellcheck disable=SC1091
  . "$repo/install/setup.bash"
  local rc=$?
  if ((had_u)); then set -u; fi
  if ((rc != 0)); then _serl_ros_err "sourcing $repo/install/setup.bash failed"; return 1; fi
  case ":${AMENT_PREFIX_PATH:-}:" in
    *":$venv:"*) ;;
    *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$venv" ;;
  esac
  local path=":$PATH:"
  path="${path//:$venv\/bin:/:}"
  path="${path#:}"
  path="${path%:}"
  export PATH="$venv/bin${path:+:$path}"
  hash -r 2>/dev/null || true
  return 0
}

if (return 0 2>/dev/null); then
  # sourced: never exit the caller's shell
  _serl_ros_main
  _serl_ros_rc=$?
  unset -f _serl_ros_say _serl_ros_err _serl_ros_is_py311 _serl_ros_build_hash _serl_ros_prepare _serl_ros_main
  if ((_serl_ros_rc != 0)); then unset _serl_ros_rc; return 1; fi
  unset _serl_ros_rc
else
  _serl_ros_main || exit 1
fi
