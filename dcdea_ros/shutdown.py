"""How our node processes end: SIGINT/SIGTERM (or an external rclpy shutdown) is a clean exit."""

from __future__ import annotations

from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException

__all__ = ["spin_until_shutdown"]


def spin_until_shutdown(spin: Callable[[], None]) -> None:
    """Run ``spin`` (e.g. ``executor.spin``) until a signal or an external shutdown ends it.

    A take racing the shutdown a signal started makes rclpy raise (RuntimeError) once the
    context is no longer ok: that is a clean exit too; any other error propagates.
    """
    try:
        spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001
        if rclpy.ok():
            raise
