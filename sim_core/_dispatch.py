"""Calling a numba dispatcher's compiled function directly (no ROS, no model: a utility)."""
from __future__ import annotations

__all__ = ["compiled_overload"]


def compiled_overload(dispatcher, args):
    """The compiled function of ``dispatcher`` for the types of ``args``, to be called directly: a
    per-call saving of the dispatcher's type resolution (~0.5 us for the 20 arguments of
    ``kernels.advance``). For callers that bind arguments of fixed types (their own arrays, a
    float, an int), so the resolution can be done once; the dispatcher itself when the overload
    cannot be found (numba's ``Dispatcher.get_overload``). ``dispatcher`` must have been called
    with such arguments before (compiled or loaded from the cache)."""
    try:
        return dispatcher.get_overload(tuple(dispatcher.typeof_pyval(a) for a in args))
    except (AttributeError, KeyError, TypeError, ValueError):
        return dispatcher
