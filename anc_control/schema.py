"""The parameter schemas, re-exported from the ground floor :mod:`anc_core.schema` (where they
live, so that the plant cores need nothing of :mod:`anc_control`)."""
from anc_core.schema import COUNT, MAX_ORDER, Param, PreparedChange, Schema, StaleChange

__all__ = ['Param', 'Schema', 'MAX_ORDER', 'COUNT', 'StaleChange', 'PreparedChange']
