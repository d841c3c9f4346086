"""The process's one record of running sample clocks (anc_suite.ros.host.CLOCKS), shared by the
realtime host's clock and the plant node's tick thread: the switch interval is lowered while any
runs and restored by the last to stop; the garbage collector is held while any clock that asks
for it runs."""
import gc
import sys

from anc_suite.ros.host import CLOCKS, SWITCH_INTERVAL_S


def test_the_last_clock_restores_what_the_first_found():
    before, enabled = sys.getswitchinterval(), gc.isenabled()
    plant, host = object(), object()
    try:
        CLOCKS.start(plant)
        assert sys.getswitchinterval() <= SWITCH_INTERVAL_S and gc.isenabled() == enabled
        CLOCKS.start(host, hold_gc=True)
        assert not gc.isenabled()
        CLOCKS.stop(plant)             # the host still runs: its settings stay
        assert sys.getswitchinterval() <= SWITCH_INTERVAL_S and not gc.isenabled()
        CLOCKS.stop(host)
        assert sys.getswitchinterval() == before and gc.isenabled() == enabled
        assert gc.get_freeze_count() == 0
    finally:
        for owner in (plant, host):    # a failed assertion must not leave a clock registered
            if owner in CLOCKS._running:
                CLOCKS.stop(owner)
