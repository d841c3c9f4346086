"""Declared, validated node parameters changed live at sample boundaries.

Every node declares its parameters from its section's schema (:mod:`anc_compose.registry`: the
node's own parameters and its core's, each a :class:`~anc_control.schema.Param`): the
description names the unit and the domain (the valid choices as ``a | b``), the descriptor
carries ``FloatingPointRange`` / ``IntegerRange`` and ``read_only`` (:func:`descriptor`). A set
request is

1. coerced (an integer sent for a double parameter becomes a double — pre-set callback);
2. checked in the on-set callback against its parameter's domain, then validated against the
   current state *plus* the changes still queued (:meth:`SampleNode.try_configure`: the core's
   own ``prepare``, which validates and computes the new settings without touching the core, or
   ``configure`` on a deep copy; the core's ValueError message is the reason returned to the
   caller; no state changes on refusal);
3. queued in the post-set callback and applied by :meth:`SampleNode.apply_pending` right before
   the node processes its next sample (a prepared change only has its cheap half left, the
   core's ``apply_prepared``: :meth:`SampleNode.configure_core`). The sample index at which a
   change took effect is logged (``parameter change at k=…``, visible on ``/rosout`` and in a
   bag that records it) and kept in :attr:`SampleNode.changes`.
"""
from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from anc_compose.node_params import DIAGNOSTICS_PARAMS
from anc_control.schema import Param, StaleChange

# --------------------------------------------------------------------------------------------
# parameters
_KINDS = {'double[]': Parameter.Type.DOUBLE_ARRAY, 'string[]': Parameter.Type.STRING_ARRAY,
          'integer[]': Parameter.Type.INTEGER_ARRAY, 'double': Parameter.Type.DOUBLE,
          'integer': Parameter.Type.INTEGER, 'string': Parameter.Type.STRING,
          'bool': Parameter.Type.BOOL}


def describe(p: Param) -> str:
    """The descriptor text of a parameter: its doc, its unit and its domain (the choices as
    ``a | b``)."""
    unit = f' ({p.unit})' if p.unit else ''
    return f'{p.doc[:1].upper()}{p.doc[1:]}{unit}; {p.domain()}.'


def descriptor(p: Param) -> ParameterDescriptor:
    """The ROS descriptor of a parameter: :func:`describe`, ``read_only``, the choices in
    ``additional_constraints`` (``one of: a, b``) and, for a number with a finite bound, an
    ``IntegerRange`` / ``FloatingPointRange`` (inclusive, as ROS defines them: an open bound
    is in the text and checked by the node)."""
    d = ParameterDescriptor(description=describe(p), read_only=p.read_only)
    if p.choices:
        d.additional_constraints = 'one of: ' + ', '.join(str(c) for c in p.choices)
    if p.numeric and (math.isfinite(p.lo) or math.isfinite(p.hi)):
        if p.kind is int:
            d.integer_range = [IntegerRange(
                from_value=int(p.lo) if math.isfinite(p.lo) else -2**63,
                to_value=int(p.hi) if math.isfinite(p.hi) else 2**63 - 1, step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(p.lo),
                                                         to_value=float(p.hi), step=0.0)]
    return d


def plain_value(v):
    """A parameter value as Python data (ROS arrays become lists)."""
    if isinstance(v, (tuple, np.ndarray)) or type(v).__name__ == 'array':
        return list(v)
    return v


def declare_param(node: Node, name: str, p: Param) -> None:
    """Declare ``name`` on ``node`` from its :class:`~anc_control.schema.Param` and check the
    start value (an override) against it (ValueError naming the parameter; rclpy's own
    exceptions for a wrong type or a value the node's callbacks refuse). An integer override of
    a double (or a double list) becomes a double; a parameter without a default is declared only
    when given; one rclpy declared already (``use_sim_time``) is left to rclpy."""
    if node.has_parameter(name):
        return
    overrides = node._parameter_overrides
    over = overrides.get(name)
    if over is not None and p.kind is float and over.type_ == Parameter.Type.INTEGER:
        overrides[name] = Parameter(name, value=float(over.value))
    if (over is not None and p.kind is list and p.item is float
            and over.type_ == Parameter.Type.INTEGER_ARRAY):
        overrides[name] = Parameter(name, value=[float(v) for v in over.value])
    unset = p.default is None or p.default == []
    if unset and over is None:
        return     # an unset parameter would make every list/dump request of the service fail
    node.declare_parameter(name, _KINDS[p.ros_type] if unset else p.default, descriptor(p))
    p.check(name, plain_value(node.get_parameter(name).value))


class SampleNode(Node):
    """Base of the sample-processing nodes: declared parameters with validation and queued,
    sample-boundary application; counters; in-process hooks.

    Subclasses pass their schema (:meth:`anc_compose.registry.Section.full_schema`), implement
    :meth:`validate_changes` (raise ValueError to refuse) and :meth:`apply_changes` (called at a
    sample boundary with the queued changes and the sample index).
    """

    def __init__(self, node_name: str, specs: Mapping[str, Param], *, parameter_overrides=None,
                 **node_kwargs):
        super().__init__(node_name, parameter_overrides=parameter_overrides, **node_kwargs)
        specs = {**specs, **DIAGNOSTICS_PARAMS}      # every node's /diagnostics period
        self._specs = dict(specs)
        self._pending: dict[str, Any] = {}
        self._scheduled: list[tuple[int, dict]] = []
        #: every applied change: (sample index, {name: value})
        self.changes: list[tuple[int, dict]] = []
        #: the core change last validated (:meth:`try_configure`) and how many changes had to be
        #: validated again at the boundary (:meth:`configure_core`)
        self.prepared = None
        self.reprepared = 0
        #: True in a realtime host, where changes are applied on the sample clock: their log
        #: lines wait in ``_change_log`` for :meth:`flush_change_log` on the executor thread
        self.defer_change_log = False
        self._change_log: deque[str] = deque()
        self._ready = False          # declarations run the callbacks too: ignore them
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self._declare(specs)

    #: False in a console script whose strict checks (:mod:`anc_suite.ros.args`) refuse them
    WARN_UNUSED = True

    def warn_unused_overrides(self) -> None:
        """Log the given parameters this node does not have (a typo, or a ``-p`` meant for
        another node): rclpy would ignore them silently."""
        if not SampleNode.WARN_UNUSED:
            return
        unused = sorted(n for n in self._parameter_overrides
                        if n not in self._specs and not self.has_parameter(n) and n != 'strict')
        if unused:
            self.get_logger().warning(f'ignoring parameter(s) that this node does not have: '
                                      f'{", ".join(unused)}')

    def declare_specs(self, specs: Mapping[str, Param]) -> None:
        """Declare more parameters (e.g. the plant's physics, known once ``plant`` is read)."""
        ready, self._ready = self._ready, False
        try:
            self._specs.update(specs)
            self._declare(specs)
        finally:
            self._ready = ready

    def ready(self) -> None:
        """Start validating and queueing parameter changes (call once the core exists)."""
        self._ready = True
        self.warn_unused_overrides()

    # -- declaration --------------------------------------------------------------------------
    def _declare(self, specs: Mapping[str, Param]) -> None:
        from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

        for name, p in specs.items():
            try:
                declare_param(self, name, p)
            except InvalidParameterValueException as exc:
                raise ValueError(f'parameter {name}: {exc}') from None
            except InvalidParameterTypeException as exc:
                raise ValueError(f'parameter {name} must be of type {p.ros_type}: {exc}') from None

    def param(self, name: str):
        """Current value of a declared parameter (None when declared without a value)."""
        p = self._parameters.get(name)
        if p is None or p.type_ == Parameter.Type.NOT_SET:
            return None
        return plain_value(p.value)

    def params(self, names=None) -> dict:
        """``{name: value}`` of the declared parameters (those set), optionally only ``names``."""
        names = self._specs if names is None else names
        out = {}
        for n in names:
            v = self.param(n)
            if v is not None:
                out[n] = v
        return out

    def core_params(self) -> dict:
        return {n: v for n, v in self.params().items() if self._specs[n].core}

    # -- callbacks ------------------------------------------------------------------------------
    def _pre_set(self, parameters):
        out = []
        for p in parameters:
            s = self._specs.get(p.name)
            if s is not None and s.kind is float and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, value=float(p.value))
            out.append(p)
        return out

    def _on_set(self, parameters) -> SetParametersResult:
        if not self._ready:
            return SetParametersResult(successful=True)
        changes = {}
        for p in parameters:
            if p.name not in self._specs:
                continue  # use_sim_time and friends: rclpy's own
            if p.type_ == Parameter.Type.NOT_SET:
                return SetParametersResult(successful=False, reason=f'{p.name} cannot be unset')
            try:
                changes[p.name] = self._specs[p.name].check(p.name, plain_value(p.value))
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=f'{exc}')
        if not changes:
            return SetParametersResult(successful=True)
        try:
            self.validate_changes({**self._pending, **changes})
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=f'{exc}')
        except MemoryError:
            return SetParametersResult(successful=False, reason='not enough memory for '
                                       + ', '.join(f'{n}={v!r}' for n, v in changes.items()))
        return SetParametersResult(successful=True)

    def _post_set(self, parameters) -> None:
        if not self._ready:
            return
        for p in parameters:
            if p.name in self._specs:
                self._pending[p.name] = plain_value(p.value)

    # -- applied at a sample boundary -------------------------------------------------------------
    def schedule_parameters(self, changes: dict, at_sample: int) -> None:
        """In-process: set ``changes`` (validated now; ValueError if refused) so that they take
        effect exactly when this node is about to process sample ``at_sample``."""
        self.validate_changes({**self._pending, **changes})
        self._scheduled.append((int(at_sample), dict(changes)))
        self._scheduled.sort(key=lambda e: e[0])

    def apply_pending(self, k: int) -> None:
        """Apply queued changes before processing sample ``k`` (call only when something is
        pending: ``if self._pending or self._scheduled``)."""
        while self._scheduled and self._scheduled[0][0] <= k:
            _, changes = self._scheduled.pop(0)
            results = self.set_parameters([Parameter(n, value=v) for n, v in changes.items()])
            for r in results:
                if not r.successful:
                    self.get_logger().error(f'scheduled change at k={k} refused: {r.reason}')
        if not self._pending:
            return
        changes, self._pending = self._pending, {}
        self.apply_changes(changes, k)
        self.changes.append((k, dict(changes)))
        text = ', '.join(f'{n}={v!r}' for n, v in changes.items())
        self.log_change(f'parameter change at k={k}: {text}')

    def log_change(self, text: str) -> None:
        """Log an applied change; with :attr:`defer_change_log` (a node in a realtime host) the
        line waits for :meth:`flush_change_log`: logging costs the sample clock tens to hundreds
        of µs."""
        if self.defer_change_log:
            self._change_log.append(text)
        else:
            self.get_logger().info(text)

    def flush_change_log(self) -> None:
        """Log the lines :meth:`log_change` deferred (the executor thread only)."""
        while self._change_log:
            self.get_logger().info(self._change_log.popleft())

    @property
    def has_pending(self) -> bool:
        return bool(self._pending or self._scheduled)

    def validate_changes(self, changes: dict) -> None:  # pragma: no cover - overridden
        """Raise ValueError (the reason) if ``changes`` cannot be applied."""

    def apply_changes(self, changes: dict, k: int) -> None:  # pragma: no cover - overridden
        """Apply validated ``changes`` at sample ``k``."""

    # -- helpers for subclasses -------------------------------------------------------------------
    @staticmethod
    def try_configure(core, changes: dict):
        """Validate core ``changes`` off the sample clock; ValueError (the core's reason) if
        refused. A core with ``prepare`` (:class:`~anc_control.schema.PreparedChange`) validates
        without touching its state and the prepared change is returned, for
        :meth:`configure_core` at the boundary; a change that rebuilds something is also tried
        on a deep copy (a model too large for memory is refused here, not on the clock). A core
        without ``prepare`` is configured on a deep copy (None returned)."""
        if not changes:
            return None
        prepare = getattr(core, 'prepare', None)
        if prepare is None:
            copy.deepcopy(core).configure(**changes)
            return None
        prepared = prepare(**changes)
        if prepared.rebuilds:
            copy.deepcopy(core).configure(**changes)
        return prepared

    def configure_core(self, core, changes: dict, prepared) -> None:
        """At a sample boundary: apply core ``changes``. When ``prepared`` (from
        :meth:`try_configure` on the executor thread) is for exactly these changes and for the
        core's current settings, only its cheap half runs here; otherwise (a change queued or
        applied in between) the core validates it again (``configure``; counted in
        :attr:`reprepared`)."""
        if not hasattr(core, 'apply_prepared'):
            core.configure(**changes)
            return
        if prepared is not None and prepared.changes == changes:
            try:
                core.apply_prepared(prepared)
                return
            except StaleChange:
                pass
        self.reprepared += 1
        core.configure(**changes)

    def counters(self) -> dict:  # pragma: no cover - overridden
        return {}
