"""Errors that vhr raises for bad input; the CLI turns them into one line and exit code 2."""

from __future__ import annotations


class VhrError(Exception):
    """Base class of vhr's own errors."""


class InputError(VhrError, ValueError):
    """Bad user input: the message names the function, the parameter and what is valid.

    Example: ``Dome(): 'bank_size' must be >= 1, got 0``.
    """


class BackendError(VhrError, RuntimeError):
    """Mitsuba / Dr.Jit cannot run here (missing libLLVM, unknown variant)."""


def check(cond: bool, where: str, param: str, valid: str, got: object) -> None:
    """Raise :class:`InputError` ``"<where>: '<param>' must be <valid>, got <got>"`` unless *cond*."""
    if not cond:
        raise InputError(f"{where}: '{param}' must be {valid}, got {got!r}")


def check_int(value: object, where: str, param: str, minimum: int) -> None:
    """Raise :class:`InputError` unless *value* is an integer (Python or NumPy) >= *minimum*."""
    import numpy as np

    check(isinstance(value, (int, np.integer)) and value >= minimum, where, param, f"an int >= {minimum}", value)
