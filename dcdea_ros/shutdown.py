"""How our node processes end: SIGINT/SIGTERM (or an external rclpy shutdown) is a clean exit."""

from __future__ import annotations

from rclpy.executors import Executor, ExternalShutdownException

__all__ = ["SHUTDOWN_POLL_S", "spin_until_shutdown"]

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
