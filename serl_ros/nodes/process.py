"""A node's process: joining the ROS graph early, spinning one executor, stopping cleanly, leaving fast."""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
import traceback
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..core.config import SYSTEM, ConfigError, system_values
from .base import SerlNode

def _namespace_remap(args: list[str]) -> list[str]:
    """Put the node itself in the run's namespace, the `namespace` parameter (`-r __ns:=X`), unless the
    command line remaps `__ns` itself. The parameter comes from `-p namespace:=X`, else from a
    `--params-file` that sets it, else its default (/serl). Discovery counts a peer only in the run's
    namespace (SerlNode.matched), so a coordinator left in "/" while its children run in /serl was never
    counted, and a run started without a namespace parameter (the README's main job) never began."""
    if "__ns:=" in " ".join(args):
        return list(args)
    from ..core.config import read_params_file

    ns = None
    for i, a in enumerate(args[:-1]):
        if a == "--params-file" and ns is None:
            try:
                ns = read_params_file(args[i + 1]).get("namespace")
            except Exception:  # rclpy reports a missing or bad file itself, naming it
                pass
    for i, a in enumerate(args[:-1]):
        if a == "-p" and args[i + 1].startswith("namespace:="):
            ns = args[i + 1].split(":=", 1)[1]
    ns = "/" + str(ns if ns is not None else SYSTEM["namespace"].default).strip("/")
    try:  # rcl would refuse the remap with a lexer error and a traceback: name the parameter instead
        system_values({"namespace": ns})
    except ConfigError as e:
        print(f"[FATAL] bad parameter: {e}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    out = list(args)
    if "--ros-args" not in out:
        out.append("--ros-args")
    return out + ["-r", f"__ns:={ns}"]


TEARDOWN_S = 5.0  # seconds a node's teardown may take before faulthandler dumps the stacks and exits (status 1)

_BOOT: list = []  # the hidden node start_early() made, until the process's real node exists


def start_early(args: list[str] | None = None) -> None:
    """Join the ROS graph before the heavy imports (torch, MuJoCo): rclpy.init with the node's arguments and a
    hidden node (`_boot_<pid>`, no parameters, no rosout), which creates this process's DDS participant now,
    so DDS discovery between the processes of a run goes on while each imports (1.5-3 s here) instead of
    after. Participants created after those imports were matched late: the run's nodes were all built
    3.0-3.8 s after the coordinator started but matched only at 4.9-5.6 s, the machine idle in between (most
    likely the others' next periodic DDS announcement; docs/system.md, "Start-up and shutdown"). run_node
    then creates the real node in this context and removes the hidden one."""
    argv = _namespace_remap(list(sys.argv if args is None else args))
    rclpy.init(args=argv)
    ns = next(("/" + a.split(":=", 1)[1].strip("/") for a in reversed(argv) if a.startswith("__ns:=")), "/serl")
    _BOOT.append(rclpy.create_node(f"_boot_{os.getpid()}", namespace=ns, use_global_arguments=False,
                                   start_parameter_services=False, enable_rosout=False))  # fmt: skip


def run_node(factory: Callable[[], SerlNode], args: list[str] | None = None,
             own_signals: bool = False) -> int:
    """`main()` of every node: init (unless start_early did), spin a single-threaded executor, stop cleanly
    on SIGINT/SIGTERM. With `own_signals` the node handles SIGINT/SIGTERM itself (the coordinator: it must
    still talk to the others after the signal, to checkpoint and stop them)."""
    from rclpy.signals import SignalHandlerOptions

    if not _BOOT:
        argv = _namespace_remap(list(sys.argv if args is None else args))
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO if own_signals else SignalHandlerOptions.ALL)
    node = None
    rc = 0
    try:
        try:
            node = factory()
        finally:
            while _BOOT:  # the real node holds the participant now
                _BOOT.pop().destroy_node()
        node.listen_to_control()
        # One thread runs every callback (each only decodes, checks and stores). With rclpy's
        # MultiThreadedExecutor an evolution node that only waited for results used most of a core, and a
        # job's median round trip was 116 ms against 26 ms now (docs/system.md, "One executor thread").
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if hasattr(node, "main_loop"):
            # torch runs several times slower with 2 threads outside the main thread (seen here: 70 against
            # 207 TD3 updates/s), so the node's heavy work keeps the main thread and ROS spins beside it.
            spinner = threading.Thread(target=_spin_quietly, args=(executor, node), daemon=True)
            spinner.start()
            node.main_loop()
            left = node.leave_spin(timeout=5.0)
            if not left:  # the executor stays as it is (shutting it down beside a spinning thread is the race)
                node.get_logger().error("a callback did not return within 5 s of the end of main_loop; leaving anyway")
        else:
            node.spin_until_stopped(executor)
            left = True
        if left:
            executor.shutdown(timeout_sec=0.0)  # nothing spins it now (spin_until_stopped has returned)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as e:
        rc = int(e.code or 0)
    except Exception:  # reported as the interpreter would, then the same teardown and exit_process
        traceback.print_exc()
        rc = 1
    finally:
        # a teardown that hangs (seen once: a node outlived `stop`, SIGTERM and 5 s more) leaves anyway, with
        # every thread's stack in the node's log, before the coordinator's grace period ends
        faulthandler.dump_traceback_later(TEARDOWN_S, exit=True)
        try:
            if node is not None:
                rc = rc or node.exit_code
                try:
                    node.shutdown()
                finally:
                    node.trace("exit")
                    node.trace.close()
                    node.destroy_node()
            rclpy.try_shutdown()
        finally:
            faulthandler.cancel_dump_traceback_later()  # exit_process arms it again for its own part
    return rc


def exit_process(rc: int):
    """The end of a node's executable, after `run_node` has destroyed the node and shut rclpy down: flush the
    standard streams, release the DDS participant and leave without the interpreter's teardown. That teardown
    took 0.6-0.7 s per process here with torch and rclpy loaded (0.02 s this way), and every node paid it at
    the end of every run, the coordinator after its children."""
    from rclpy.utilities import get_default_context

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    faulthandler.dump_traceback_later(TEARDOWN_S, exit=True)
    get_default_context().destroy()
    os._exit(rc)


def _spin_quietly(executor, node) -> None:
    try:
        node.spin_until_stopped(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.shutdown()  # tells main_loop to return
