"""Parameter schemas: one declaration per parameter, from which everything else is generated.

A :class:`Param` gives a parameter's type, default, domain (range or choices), unit and a
one-line doc; a :class:`Schema` maps names to them. The cores check their arguments with their
schema (cross-parameter rules such as ``u_min < u_max`` stay explicit checks after the
per-parameter ones), the nodes declare their ROS parameters and descriptors from it, the
configuration of :func:`anc_compose.simulate` is validated against it and the parameter tables
of ``docs/parameters.md`` are written from it. No ROS here.

Domains
-------
A number lies in ``[lo, hi]``; ``lo_open`` / ``hi_open`` exclude a bound. Infinite values are
refused unless ``finite`` is False (then a closed infinite bound admits it: ``(0, inf]``); NaN
is always refused. Integers must be Python or numpy integers (not floats, not bools); a float
parameter takes integers and converts them. ``nullable`` (implied by a default of None) admits
None: the core then derives the value.
"""
from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

__all__ = ['Param', 'Schema', 'MAX_ORDER', 'COUNT', 'StaleChange', 'PreparedChange']

#: largest ARX order (n, m) the controllers and the identifier accept (n + m = 4000 → a 128 MB
#: RLS covariance)
MAX_ORDER = 2000

#: ROS type names of the parameter kinds
_ROS_TYPES = {float: 'double', int: 'integer', bool: 'bool', str: 'string'}


def _num(v, kind) -> str:
    """A bound as text: integers exactly, floats short (``0.5``, ``1.0``, ``1e+12``, ``inf``)."""
    if math.isinf(v):
        return 'inf' if v > 0 else '-inf'
    if kind is int:
        return str(int(v))
    s = repr(float(v))
    return s if len(s) <= 8 else f'{v:g}'


def _choice_text(c) -> str:
    return "''" if c == '' else str(c)


@dataclass(frozen=True)
class Param:
    """One parameter: type, default, domain, unit and doc (its name is its key in a
    :class:`Schema`).

    Parameters
    ----------
    default : object
        The default value (None: unset, the core derives it).
    lo, hi : float
        Bounds of a number's domain (inclusive unless ``lo_open`` / ``hi_open``).
    kind : type
        ``float``, ``int``, ``bool``, ``str`` or ``list`` (of ``item``).
    unit : str
        Unit of a number (``'1'`` for a dimensionless one).
    doc : str
        One line: what the parameter does.
    schedulable : bool
        Plants: the time-varying schedule may change it while running.
    choices : tuple
        The valid values, if they are a list.
    read_only : bool
        Nodes: fixed at start (a live change is refused).
    node : bool
        A node's own parameter (timeouts, topics, …), not an argument of the core.
    nullable : bool
        None is valid too (implied by ``default=None``).
    finite : bool
        Numbers: refuse ±inf (a closed infinite bound admits it when False).
    item : type
        Element type of a ``list`` parameter (``str`` or ``float``).
    rebuilds : tuple of str
        Cores (:class:`anc_core.core.Core`): the parts of the core a change of the parameter
        rebuilds or acts on (``'model'``, ``'dither'``, …; the core's ``_apply`` knows them);
        empty: it takes effect at the next step.
    """

    default: Any
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    kind: type = float
    unit: str = ''
    doc: str = ''
    schedulable: bool = True
    choices: tuple = ()
    read_only: bool = False
    node: bool = False
    nullable: bool = False
    finite: bool = True
    item: type = float
    rebuilds: tuple = ()

    @property
    def core(self) -> bool:
        """An argument of the core (not a node-only parameter)."""
        return not self.node

    @property
    def optional(self) -> bool:
        """None is a valid value."""
        return self.nullable or self.default is None

    @property
    def ros_type(self) -> str:
        """The ROS parameter type name (``double``, ``integer``, ``string[]``, …)."""
        if self.kind is list:
            return _ROS_TYPES[self.item] + '[]'
        return _ROS_TYPES[self.kind]

    @property
    def numeric(self) -> bool:
        return self.kind in (int, float) and not self.choices

    def interval(self) -> str:
        """``[lo, hi]`` with open ends as parentheses (an infinite end is open unless the
        parameter admits infinity)."""
        lo_closed = not self.lo_open and (math.isfinite(self.lo) or not self.finite)
        hi_closed = not self.hi_open and (math.isfinite(self.hi) or not self.finite)
        return (f'{"[" if lo_closed else "("}{_num(self.lo, self.kind)}, '
                f'{_num(self.hi, self.kind)}{"]" if hi_closed else ")"}')

    def domain(self) -> str:
        """The valid values in words (``in (0.0, inf)``, ``an integer in [1, 2000]``,
        ``one of A | B | C``, …)."""
        if self.choices:
            text = 'one of ' + ' | '.join(_choice_text(c) for c in self.choices)
        elif self.kind is bool:
            text = 'true or false'
        elif self.kind is str:
            text = 'a text'
        elif self.kind is list:
            text = 'a list of ' + ('texts' if self.item is str else 'numbers')
        elif self.kind is int:
            text = f'an integer in {self.interval()}'
        else:
            text = f'in {self.interval()}'
        return text + ' or None (unset)' if self.optional else text

    def _inside(self, v) -> bool:
        if v != v or (self.finite and math.isinf(v)):
            return False
        lo_ok = v > self.lo if self.lo_open else v >= self.lo
        hi_ok = v < self.hi if self.hi_open else v <= self.hi
        return lo_ok and hi_ok

    def _typed(self, value):
        """``value`` converted to the kind, or a sentinel when it is not of the kind."""
        kind = self.kind
        if kind is bool:
            return bool(value) if isinstance(value, (bool, np.bool_)) else _BAD
        if isinstance(value, (bool, np.bool_)):
            return _BAD
        if kind is str:
            return value if isinstance(value, str) else _BAD
        if kind is int:
            return int(value) if isinstance(value, (int, np.integer)) else _BAD
        if kind is float:
            ok = isinstance(value, (int, float, np.integer, np.floating))
            return float(value) if ok else _BAD
        if not isinstance(value, (list, tuple, np.ndarray)):
            return _BAD
        item = Param(self.item(), kind=self.item, finite=False)
        out = [item._typed(v) for v in value]
        return _BAD if any(v is _BAD for v in out) else out

    def check(self, name: str, value):
        """``value`` converted to the parameter's type; ValueError naming ``name`` and the
        domain when it is outside it."""
        if value is None and self.optional:
            return None
        v = self._typed(value)
        ok = v is not _BAD
        if ok and self.choices:
            ok = v in self.choices
        elif ok and self.numeric:
            ok = self._inside(v)
        if not ok:
            raise ValueError(f'{name} must be {self.domain()}, got {value!r}')
        return v


class _Bad:
    def __repr__(self) -> str:
        return '<not of the kind>'


_BAD = _Bad()

#: an integer count ≥ 1 (lengths, orders, sizes)
COUNT = Param(1, 1, kind=int, unit='1', doc='a count')


class Schema(Mapping):
    """An ordered, read-only mapping of parameter names to :class:`Param`.

    Parameters
    ----------
    params : mapping of str to Param
        The parameters, in the order of the docs and the node declarations.
    label : str
        What the parameters belong to, for messages (``'PDC'``, ``"plant 'duct'"``).
    """

    def __init__(self, params: Mapping[str, Param] | None = None, label: str = ''):
        self._params = dict(params or {})
        self.label = label

    def __getitem__(self, name: str) -> Param:
        return self._params[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._params)

    def __len__(self) -> int:
        return len(self._params)

    def __repr__(self) -> str:
        return f'Schema({list(self._params)}, label={self.label!r})'

    def __or__(self, other: Mapping[str, Param]) -> Schema:
        """The union (``other``'s parameters replace those of the same name)."""
        return Schema({**self._params, **other}, self.label or getattr(other, 'label', ''))

    def where(self, **flags) -> Schema:
        """The parameters whose attributes equal ``flags`` (``where(node=True)``)."""
        return Schema({n: p for n, p in self._params.items()
                       if all(getattr(p, k) == v for k, v in flags.items())}, self.label)

    def updated(self, **changes) -> Schema:
        """Every parameter with its fields ``changes`` replaced (``updated(read_only=True)``)."""
        return Schema({n: replace(p, **changes) for n, p in self._params.items()}, self.label)

    def with_defaults(self, defaults: Mapping[str, Any]) -> Schema:
        """The same parameters with other defaults for those named in ``defaults``."""
        return Schema({n: replace(p, default=defaults[n]) if n in defaults else p
                       for n, p in self._params.items()}, self.label)

    def defaults(self) -> dict:
        """``{name: default}`` of every parameter."""
        return {n: p.default for n, p in self._params.items()}

    def check(self, values: Mapping[str, Any]) -> dict:
        """``values`` checked parameter by parameter and converted (unknown names and values
        outside their domain raise ValueError naming them)."""
        unknown = [n for n in values if n not in self._params]
        if unknown:
            what = f'{self.label} parameter(s)' if self.label else 'parameter(s)'
            raise ValueError(f'unknown {what} {sorted(unknown)}; valid: {", ".join(self._params)}')
        return {n: self._params[n].check(n, v) for n, v in values.items()}

    def complete(self, values: Mapping[str, Any]) -> dict:
        """The defaults updated with ``values`` checked (see :meth:`check`)."""
        return {**self.defaults(), **self.check(values)}

    def numpydoc(self, indent: str = '    ', width: int = 96) -> str:
        """A numpydoc ``Parameters`` section of every parameter: its type, default, domain,
        unit and doc (what a core's class docstring shows; :class:`anc_core.core.Core`)."""
        import textwrap

        lines = [f'{indent}Parameters', f'{indent}----------']
        for name, p in self._params.items():
            kind = ('{' + ', '.join(repr(c) for c in p.choices) + '}' if p.choices
                    else f'list of {p.item.__name__}' if p.kind is list else p.kind.__name__)
            if p.optional and not p.choices:
                kind += ' or None'
            lines.append(f'{indent}{name} : {kind}, default {p.default!r}')
            text = (p.doc[:1].upper() + p.doc[1:]).rstrip('.') + '.' if p.doc else ''
            if p.numeric:
                unit = f'; unit: {p.unit}' if p.unit and p.unit != '1' else ''
                text += f' Valid: {p.domain()}{unit}.'
            lines += textwrap.wrap(text.strip(), width=width, initial_indent=indent * 2,
                                   subsequent_indent=indent * 2)
        return '\n'.join(lines)


# --------------------------------------------------------------------------------------------
# live changes in two halves
class StaleChange(ValueError):
    """A :class:`PreparedChange` given to a core whose settings changed since it was prepared
    (nothing was applied: prepare the change again against the current settings)."""


@dataclass(frozen=True, eq=False)
class PreparedChange:
    """A validated change of a core's settings, ready to be applied (the cores'
    ``prepare(**changes)`` → ``apply_prepared(prepared)``; ``configure`` is both at once).

    ``prepare`` is pure and holds the whole validation, so it can run on another thread than the
    sample clock; ``apply_prepared`` only assigns the settings and rebuilds what the change needs.
    ``base`` is the core's settings the change was computed against: a core refuses
    (:class:`StaleChange`) a prepared change whose base is no longer its own.

    Attributes
    ----------
    changes : dict
        The requested changes, as given to ``prepare``.
    base : object
        The core's settings when prepared (compared by the core at apply time).
    new : object
        The core's own data for the apply (the full validated new settings, …).
    rebuilds : bool
        True when applying allocates (a model, a filter or a dither is rebuilt).
    """

    changes: dict
    base: Any
    new: Any
    rebuilds: bool
