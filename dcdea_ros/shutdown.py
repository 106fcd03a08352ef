"""How our node processes start and end.

* ``run_node``: the ``main()`` of a node program: rclpy.init (a bad ``--ros-args`` or params file
  exits 2 with a message), build the node (a bad parameter or scene exits 2 naming it), spin
  until SIGINT/SIGTERM or an external shutdown (exit 0), always destroy the node and shut down.
* ``spin_until_shutdown``: the spin loop itself, with bounded waits.
"""

from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor

from sim_core.params import ConfigError

__all__ = ["SHUTDOWN_POLL_S", "init_ros", "run_node", "spin_until_shutdown"]

# The executor's wait is bounded so that the context is re-checked this often. rclpy's signal
# handler shuts the context down and wakes the executor's wait set; under load we saw that wake
# lost about once in 40 SIGTERMs (faulthandler: the main thread still in wait_set.wait with the
# context already shut down, the stepping thread already gone), leaving the process up forever.
# A bounded wait costs 10 wake-ups a second and ends the process within this bound instead.
SHUTDOWN_POLL_S = 0.1


def spin_until_shutdown(executor: Executor, poll_s: float = SHUTDOWN_POLL_S) -> None:
    """Spin ``executor`` until a signal or an external shutdown ends its context.

    A take racing the shutdown a signal started makes rclpy raise (RuntimeError) once the
    context is no longer ok: that is a clean exit too; any other error propagates.
    """
    context = executor.context
    try:
        while context.ok():
            executor.spin_once(timeout_sec=poll_s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001
        if context.ok():
            raise


def init_ros(prog: str, argv: list[str], **kwargs) -> bool:
    """rclpy.init; False (after a one-line message on stderr) for bad ROS arguments."""
    try:
        rclpy.init(args=argv, **kwargs)
        return True
    except Exception as exc:  # noqa: BLE001 - e.g. a malformed --params-file
        print(f"{prog}: error: bad ROS arguments or params file: {exc}", file=sys.stderr)
        return False


def run_node(prog: str, make_node: Callable[[], rclpy.node.Node], argv: list[str] | None = None, *,
             start: Callable[[rclpy.node.Node], None] | None = None,
             stop: Callable[[rclpy.node.Node], None] | None = None) -> int:
    """Exit status of a node program (see the module doc). ``start(node)`` runs just before the
    spin, ``stop(node)`` before the node is destroyed (only if it was built)."""
    if not init_ros(prog, sys.argv if argv is None else argv):
        return 2
    node = None
    try:
        try:
            node = make_node()
        except (ConfigError, ValueError, TypeError) as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # noqa: BLE001 - rclpy's parameter exceptions name the parameter
            print(f"{prog}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if start is not None:
            start(node)
        spin_until_shutdown(executor)
        return 0
    finally:
        if node is not None:
            if stop is not None:
                stop(node)
            node.destroy_node()
        rclpy.try_shutdown()
