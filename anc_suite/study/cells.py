"""Markdown table cells of the study's report: numbers and 95 % intervals, a dash or nothing
where a value is missing or not finite."""
from __future__ import annotations

import math

__all__ = ['num', 'ci']


def num(v, digits: int = 1) -> str:
    """``v`` with ``digits`` decimals; '—' for None or a non-finite float."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '—'
    return f'{v:.{digits}f}'


def ci(v, digits: int = 1) -> str:
    """`` [lo, hi]`` of an interval; '' when it is missing or has a non-finite end."""
    if not v or any(x is None or not math.isfinite(x) for x in v):
        return ''
    return f' [{v[0]:.{digits}f}, {v[1]:.{digits}f}]'
