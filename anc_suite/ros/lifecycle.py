"""Managed (lifecycle) sample nodes: the standard ``lifecycle_msgs`` state machine on a node of
the suite.

A node that mixes in :class:`ManagedNode` (the controllers and the identifier) serves the
standard lifecycle services of rclpy's state machine — ``~/change_state``, ``~/get_state``,
``~/get_available_states``, ``~/get_available_transitions``, ``~/get_transition_graph`` — and
publishes ``~/transition_event``, so any ROS 2 lifecycle client drives it::

    unconfigured --configure--> inactive --activate--> active
    active --deactivate--> inactive --cleanup--> unconfigured     (any --shutdown--> finalized)

What the states mean here:

* **active**: the node processes its samples and publishes its outputs (a controller drives the
  plant or is ready to: a switch may hand it the plant at any sample boundary);
* **inactive** (and unconfigured): the node publishes nothing on its outputs and its core does
  not step; it keeps taking its inputs (so that nothing queues up) and takes up the samples
  again, in index order, once activated;
* **cleanup** discards what the core learnt: the next configure starts from a fresh core built
  from the current parameters.

The read-only ``autostart`` parameter (default true) runs configure and activate at start, so
that a node behaves as an unmanaged one does; ``autostart:=false`` leaves it unconfigured,
waiting for a lifecycle manager.
"""
from __future__ import annotations

from typing import Callable

from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn

from anc_control.schema import Param, Schema

__all__ = ['AUTOSTART', 'LIFECYCLE_PARAMS', 'ManagedNode', 'STATES']

#: the read-only ``autostart`` parameter of every managed node
AUTOSTART = Param(True, kind=bool, node=True, read_only=True,
                  doc='managed node: configure and activate at start (false: wait unconfigured '
                      'for a lifecycle manager, through ~/change_state)')

#: the parameters a managed node declares besides its section's
LIFECYCLE_PARAMS = Schema({'autostart': AUTOSTART})

#: the primary states' labels (lifecycle_msgs/State)
STATES = ('unconfigured', 'inactive', 'active', 'finalized')


class ManagedNode(LifecycleNodeMixin):
    """The lifecycle of a sample node (mixed in after the node's own base, started by
    :meth:`start_lifecycle` once the node is built).

    Subclasses override the hooks :meth:`lifecycle_configure`, :meth:`lifecycle_activate`,
    :meth:`lifecycle_deactivate` and :meth:`lifecycle_cleanup`; a hook that raises ValueError
    refuses the transition (logged with the reason, the node stays where it was). The hot path
    reads :attr:`lifecycle_active` (a plain attribute: one load per sample).
    """

    #: True while the node is in the primary state active
    lifecycle_active = False

    def start_lifecycle(self) -> None:
        """Create the state machine and its services; with ``autostart`` configure and activate."""
        LifecycleNodeMixin.__init__(self)
        self.lifecycle_transitions = 0
        if bool(self.param('autostart')):                    # type: ignore[attr-defined]
            self.trigger_configure()
            self.trigger_activate()
            if not self.lifecycle_active:
                self._logger.error(f'autostart: the node is {self.lifecycle_state}, not active')

    @property
    def lifecycle_state(self) -> str:
        """The current state's label (``unconfigured``, ``inactive``, ``active``, …)."""
        return str(self._state_machine.current_state[1])

    # -- the transitions (rclpy calls them; each runs the subclass's hook) ---------------------
    def _hook(self, name: str, hook: Callable[[], None], state: LifecycleState,
              base: Callable[[LifecycleState], TransitionCallbackReturn]) -> TransitionCallbackReturn:
        try:
            hook()
        except ValueError as exc:
            self._logger.error(f'lifecycle {name} refused: {exc}')
            return TransitionCallbackReturn.FAILURE
        self.lifecycle_transitions += 1
        return base(state)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._hook('configure', self.lifecycle_configure, state, super().on_configure)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = self._hook('activate', self.lifecycle_activate, state, super().on_activate)
        if ret == TransitionCallbackReturn.SUCCESS:
            self.lifecycle_active = True
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # the hook first (a driving controller in a realtime host hands the plant over to a
        # fade), then the sample path stops publishing
        ret = self._hook('deactivate', self.lifecycle_deactivate, state, super().on_deactivate)
        if ret == TransitionCallbackReturn.SUCCESS:
            self.lifecycle_active = False
        return ret

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._hook('cleanup', self.lifecycle_cleanup, state, super().on_cleanup)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.lifecycle_active = False
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.lifecycle_active = False
        return super().on_error(state)

    # -- hooks ---------------------------------------------------------------------------------
    def lifecycle_configure(self) -> None:
        """unconfigured → inactive (raise ValueError to refuse)."""

    def lifecycle_activate(self) -> None:
        """inactive → active."""

    def lifecycle_deactivate(self) -> None:
        """active → inactive (once it returned, the node publishes nothing)."""

    def lifecycle_cleanup(self) -> None:
        """inactive → unconfigured."""
