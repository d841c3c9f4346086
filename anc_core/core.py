"""The base of the numerical cores whose parameters are a :class:`~anc_core.schema.Schema`.

A core declares its parameters once, in its schema: the default, the domain, the unit, the doc
and (``Param.rebuilds``) the parts of the core a change of the parameter rebuilds. From that
:class:`Core` gives every core the same

* constructor, ``Core(**values)``: unknown names refused (naming them and the valid ones), the
  defaults filled in, every value checked, then the core's own rules between parameters
  (:meth:`Core._validate`), then :meth:`Core._build`;
* settings object, :attr:`Core.settings` (a copy of the validated values);
* live change in two halves (see :class:`~anc_core.schema.PreparedChange`): :meth:`Core.prepare`
  validates against the current settings and computes the parts to rebuild, touching nothing;
  :meth:`Core.apply_prepared` refuses a change prepared against other settings
  (:class:`~anc_core.schema.StaleChange`) and hands the core the old settings, the new ones and
  the parts (:meth:`Core._apply`); :meth:`Core.configure` is both at once.

What a parameter's change does lives in one place: its ``rebuilds`` tags in the schema, and the
core's :meth:`Core._apply` for each tag. A parameter without tags takes effect at the next step
(the core reads it from its settings). No ROS here.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from anc_core.schema import PreparedChange, Schema, StaleChange

__all__ = ['Core']


class Core:
    """Base of a schema-declared core (see the module notes).

    Subclasses set :attr:`SCHEMA` and :attr:`ALLOCATES`, and override :meth:`_validate` (rules
    between parameters), :meth:`_build` (construction from ``self._p``) and :meth:`_apply`.
    """

    #: the core's parameters
    SCHEMA: ClassVar[Schema] = Schema()
    #: the ``rebuilds`` tags whose change allocates (a model, a filter, a dither is rebuilt):
    #: what :attr:`PreparedChange.rebuilds` reports
    ALLOCATES: ClassVar[frozenset] = frozenset()

    def __init_subclass__(cls, **kwargs: Any):
        """A subclass's docstring gets its ``Parameters`` section from its schema (before its
        ``Notes``, or at the end): each parameter is declared once, in the schema."""
        super().__init_subclass__(**kwargs)
        doc = cls.__dict__.get('__doc__')
        if doc and 'SCHEMA' in cls.__dict__ and '\n    Parameters\n    ----------' not in doc:
            section = cls.SCHEMA.numpydoc()
            head, sep, tail = doc.partition('\n    Notes\n    -----')
            cls.__doc__ = (head.rstrip() + '\n\n' + section + '\n' + (sep + tail if sep else '\n    '))

    def __init__(self, **values: Any):
        raw = self._raw_values(self._known(values), {})
        self._raw = {**self.SCHEMA.defaults(), **raw}
        self._p = self._validate(self._raw)
        self._build()

    # ------------------------------------------------------------------ hooks
    @classmethod
    def _validate(cls, raw: Mapping[str, Any]) -> dict:
        """A full parameter set checked parameter by parameter (ValueError naming it); a core
        adds its rules between parameters and derived values here."""
        return cls.SCHEMA.check(raw)

    @classmethod
    def _raw_values(cls, values: dict, base: Mapping[str, Any]) -> dict:
        """``values`` as the core keeps them before validation (e.g. a list for an array);
        ``base`` is the current raw settings (empty at construction)."""
        return values

    def _build(self) -> None:
        """Construct the core's state from ``self._p``."""

    def _apply(self, old: dict, new: dict, parts: frozenset) -> Any:
        """Apply validated settings: ``new`` is already ``self._p``; ``parts`` are the
        ``rebuilds`` tags of the parameters that changed. Returns what :meth:`apply_prepared`
        returns."""
        return None

    # ------------------------------------------------------------------ settings
    @classmethod
    def _label(cls) -> str:
        return cls.SCHEMA.label or cls.__name__

    @classmethod
    def _known(cls, values: Mapping[str, Any]) -> dict:
        unknown = sorted(set(values) - set(cls.SCHEMA))
        if unknown:
            raise ValueError(f'unknown {cls._label()} parameter(s): {unknown}; valid: '
                             f'{", ".join(cls.SCHEMA)}')
        return dict(values)

    @property
    def settings(self) -> dict:
        """The current (validated) settings, a copy."""
        return dict(self._p)

    def _echo(self, name: str) -> Any:
        if name not in self.SCHEMA:            # hasattr() then says False, as for any attribute
            raise AttributeError(f'{type(self).__name__} has no parameter {name!r}')
        return self._p[name]

    @property
    def y_limit(self) -> float:
        """The plausibility bound on the inputs (see the schema)."""
        return self._echo('y_limit')

    @property
    def freeze(self) -> bool:
        """The fixed baseline is on: nothing adapts (see the schema)."""
        return self._echo('freeze')

    def parts_changed(self, old: Mapping[str, Any], new: Mapping[str, Any]) -> frozenset:
        """The ``rebuilds`` tags of the parameters whose value differs between ``old`` and
        ``new``."""
        schema = self.SCHEMA
        return frozenset(t for k in schema if old[k] != new[k] for t in schema[k].rebuilds)

    # ------------------------------------------------------------------ live changes
    def prepare(self, **changes: Any) -> PreparedChange:
        """Validate ``changes`` against the current settings (ValueError naming the parameter,
        nothing changed) and compute the new settings and the parts to rebuild, touching
        nothing: the half of :meth:`configure` for another thread than the sample clock."""
        raw = {**self._raw, **self._raw_values(self._known(changes), self._raw)}
        new = self._validate(raw)
        parts = self.parts_changed(self._p, new)
        return PreparedChange(dict(changes), self._raw, (raw, new, parts),
                              bool(parts & self.ALLOCATES))

    def apply_prepared(self, prepared: PreparedChange) -> Any:
        """Apply a change from :meth:`prepare`; :class:`~anc_core.schema.StaleChange` and
        nothing changed when the settings changed since it was prepared."""
        if prepared.base is not self._raw:
            raise StaleChange(f'{self._label()} change {sorted(prepared.changes)} was prepared '
                              f'against other settings')
        raw, new, parts = prepared.new
        old = self._p
        self._raw, self._p = raw, new
        return self._apply(old, new, parts)

    def configure(self, **changes: Any) -> Any:
        """Change settings between samples: :meth:`prepare` and :meth:`apply_prepared` at once
        (everything validated first; on error nothing changes)."""
        return self.apply_prepared(self.prepare(**changes))
