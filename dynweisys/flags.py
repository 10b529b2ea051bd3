"""Per-sample quality flags shared by all processing stages.

A sample that cannot be processed is never dropped and never turned into a silent NaN: the
output arrays keep their length, the value is NaN *and* the sample's :class:`SampleFlag` says
why. Flags combine with ``|``; ``SampleFlag.OK`` (0) means the value is valid.

Stages add to the flags of a sample; a later stage keeps the flags of the earlier ones.
"""

from __future__ import annotations

import enum

import numpy as np

__all__ = ["SampleFlag", "reasons", "describe", "ok", "empty_flags"]


class SampleFlag(enum.IntFlag):
    """Why a sample is not (fully) valid.

    Attributes
    ----------
    OK
        Nothing wrong.
    PRESSURE_MISSING
        A cylinder pressure is missing or not finite (NaN, inf).
    PRESSURE_RANGE
        A cylinder pressure lies outside the sensor range.
    VELOCITY_INVALID
        A cylinder stroke velocity needed for friction or line-drop compensation is missing or
        not finite.
    END_STROKE
        A cylinder is at (or within a margin of) an end stop: the force is partly carried by the
        cylinder walls and not measurable by pressures (thesis 4.1.1, fig. 4.4).
    POSITION_UNKNOWN
        The loader position (φ_BM, φ_4) is missing, not finite, or the closed chain cannot be
        assembled there.
    IMU_FAULT
        An IMU signal is missing, frozen or implausible.
    NOT_DETERMINABLE
        The quantity is mathematically not determinable at this sample (e.g. the payload
        solver's denominator of eq. 4.42 is near zero).
    STANDSTILL
        The machine stands still; friction direction is unknown (thesis 4.1.2.1, A.6).
    """

    OK = 0
    PRESSURE_MISSING = enum.auto()
    PRESSURE_RANGE = enum.auto()
    VELOCITY_INVALID = enum.auto()
    END_STROKE = enum.auto()
    POSITION_UNKNOWN = enum.auto()
    IMU_FAULT = enum.auto()
    NOT_DETERMINABLE = enum.auto()
    STANDSTILL = enum.auto()


_REASONS = {
    SampleFlag.PRESSURE_MISSING: "cylinder pressure missing or not finite",
    SampleFlag.PRESSURE_RANGE: "cylinder pressure outside the sensor range",
    SampleFlag.VELOCITY_INVALID: "cylinder velocity missing or not finite",
    SampleFlag.END_STROKE: "cylinder at or near an end stop (force not measurable)",
    SampleFlag.POSITION_UNKNOWN: "loader position unknown or not assemblable",
    SampleFlag.IMU_FAULT: "IMU signal faulty",
    SampleFlag.NOT_DETERMINABLE: "quantity not determinable at this sample",
    SampleFlag.STANDSTILL: "machine at standstill",
}


def reasons(flag: int) -> list[str]:
    """Human-readable reasons for a flag value.

    Parameters
    ----------
    flag : int
        A :class:`SampleFlag` value (or its integer).

    Returns
    -------
    list of str
        One reason per set bit, in declaration order; empty for ``OK``.

    Examples
    --------
    >>> reasons(SampleFlag.PRESSURE_MISSING | SampleFlag.END_STROKE)
    ['cylinder pressure missing or not finite', 'cylinder at or near an end stop (force not measurable)']
    """
    f = int(flag)
    out = [text for bit, text in _REASONS.items() if f & int(bit)]
    unknown = f & ~sum(int(b) for b in _REASONS)
    if unknown:
        out.append(f"unknown flag bits 0x{unknown:x}")
    return out


def describe(flag: int) -> str:
    """One-line description of a flag value (``"ok"`` if none set)."""
    r = reasons(flag)
    return "; ".join(r) if r else "ok"


def ok(flags) -> np.ndarray | bool:
    """True where no flag is set (element-wise for arrays)."""
    arr = np.asarray(flags)
    res = arr == 0
    return bool(res) if arr.ndim == 0 else res


def empty_flags(n: int) -> np.ndarray:
    """An all-``OK`` flag array of length ``n`` (dtype int64)."""
    return np.zeros(int(n), dtype=np.int64)
