"""Input checks shared by the Rust-backed API and the reference (``docs/filter.md``, "Input")."""

from __future__ import annotations

import math
import numbers

import numpy as np
from numpy.typing import NDArray

from .errors import BranchfilterTypeError, BranchfilterValueError

_DTYPES = "bool, an integer type, float16, float32 or float64"
INT31_MAX = 2**31 - 1


def as_mask(mask: object, name: str = "mask") -> NDArray[np.uint8]:
    """Return ``mask`` as a 2-D ``uint8`` array whose non-zero bytes are foreground.

    One-byte inputs (bool, int8, uint8) come back as views in their own memory layout, so the
    Rust core reads them without a copy; wider types are compared with zero. The input is never
    modified.

    Raises
    ------
    TypeError
        For None, objects numpy cannot turn into a numeric array, and object, complex, string,
        datetime or extended-precision float dtypes.
    ValueError
        For arrays that are not 2-D, have an empty axis, or hold NaN or infinity.
    """
    if mask is None:
        raise BranchfilterTypeError(f"{name} must be a 2-D array, got None")
    try:
        array = np.asarray(mask)
    except (TypeError, ValueError) as exc:
        raise BranchfilterValueError(f"{name} could not be read as a 2-D array: {exc}") from exc
    dtype = array.dtype
    if dtype.kind not in "biuf" or (dtype.kind == "f" and dtype.itemsize > 8):
        raise BranchfilterTypeError(f"{name} must have dtype {_DTYPES}; got dtype {dtype}")
    if array.ndim != 2:
        raise BranchfilterValueError(
            f"{name} must be 2-D, got a {array.ndim}-D array of shape {array.shape}"
        )
    if 0 in array.shape:
        raise BranchfilterValueError(
            f"{name} must have at least one row and one column, got shape {array.shape}"
        )
    if dtype.kind == "f" and not np.isfinite(array).all():
        raise BranchfilterValueError(
            f"{name} contains NaN or infinity; threshold probability maps before filtering"
        )
    if dtype.itemsize == 1:
        return array.view(np.uint8)
    return (array != 0).view(np.uint8)


def check_int(name: str, value: object, low: int, high: int = INT31_MAX) -> int:
    """Return ``value`` as a Python int after checking its type and that ``low <= value <= high``.

    Python and numpy integers are accepted; bool is not an integer here.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise BranchfilterTypeError(
            f"{name} must be an integer, got {type(value).__name__} {value!r}"
        )
    value = int(value)
    if not low <= value <= high:
        raise BranchfilterValueError(f"{name} must be an integer in {low}..{high}, got {value}")
    return value


def check_float(name: str, value: object, low: float, high: float = math.inf) -> float:
    """Return ``value`` as a float after checking that it is a number (not bool), finite, and
    that ``low <= value <= high``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.number)):
        raise BranchfilterTypeError(
            f"{name} must be a number, got {type(value).__name__} {value!r}"
        )
    number = float(value)
    if not (math.isfinite(number) and low <= number <= high):
        bounds = f"finite and >= {low:g}" if math.isinf(high) else f"in {low:g}..{high:g}"
        raise BranchfilterValueError(f"{name} must be {bounds}, got {value}")
    return number


def check_threads(threads: object) -> int | None:
    """``threads`` is None (the default: see ``default_threads``) or an integer >= 1."""
    return None if threads is None else check_int("threads", threads, 1, 1024)


def check_max_num_iter(max_num_iter: object) -> int | None:
    """None or an integer >= 1; counts beyond 32 bits cannot be reached and mean "until done"."""
    if max_num_iter is None:
        return None
    value = check_int("max_num_iter", max_num_iter, 1, high=2**63 - 1)
    return None if value > 2**32 - 1 else value


def check_bool(name: str, value: object) -> bool:
    """Return ``value`` as a bool after checking that it is one (Python's or numpy's)."""
    if not isinstance(value, (bool, np.bool_)):
        raise BranchfilterTypeError(f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def check_choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    """Return ``value`` after checking that it is one of the strings ``choices``."""
    if not isinstance(value, str):
        raise BranchfilterTypeError(
            f"{name} must be a string, one of {choices}; got {type(value).__name__}"
        )
    if value not in choices:
        raise BranchfilterValueError(f"{name} must be one of {choices}, got {value!r}")
    return str(value)


def check_hint(
    shape: tuple[int, ...], stable_hint: object, hint_relief: object
) -> tuple[NDArray[np.uint8] | None, int]:
    """The hysteresis hint (``docs/temporal.md``): None or a mask of ``shape``, and its relief
    in px (an integer in 0..65535)."""
    relief = check_int("hint_relief", hint_relief, 0, 65535)
    if stable_hint is None:
        return None, relief
    hint = as_mask(stable_hint, "stable_hint")
    if hint.shape != shape:
        raise BranchfilterValueError(
            f"stable_hint must have the mask's shape {shape}, got {hint.shape}"
        )
    return hint, relief
