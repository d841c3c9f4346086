"""A simulated rig as a JACK client: the acoustic path between a loudspeaker and a microphone.

``python -m anc_suite.testing.jackrig [--server NAME] [--name rig] …`` registers ``<name>:in``
(the loudspeaker's drive) and ``<name>:out`` (the microphone) and, in every JACK cycle, writes
``out`` = h * ``in`` + a tone + sensor noise (:class:`anc_plants.audio.RigPath`, at the server's
rate). The default path is 0.5 ms of air (24 samples at 48 kHz) and a first-order decay with a
0.5 ms time constant, DC gain 1; ``--ir FILE`` takes an impulse response at the server's rate
(.npy, .csv, .wav, .mat, as a ``fir`` plant's). It runs until SIGINT/SIGTERM (or ``--seconds``),
then prints one line: cycles, xruns. Wire it to the adapter with ``audio_io``'s ``input_port:=
rig:out`` and ``output_port:=rig:in``. Exit 1 with a one-line message when no server runs.
"""
from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from anc_plants.audio import RigPath
from anc_plants.data import load_signal

__all__ = ['default_path', 'main', 'DummyServer', 'jack_missing']


def jack_missing() -> str | None:
    """Why a JACK run cannot happen here (no jackd, no JACK-Client package, no libjack), or None."""
    if shutil.which('jackd') is None:
        return 'jackd is not installed (apt-get install jackd2)'
    try:
        import jack  # noqa: F401
    except ImportError:
        return 'the JACK-Client package is not installed (pip install JACK-Client)'
    except OSError as exc:
        return f'libjack is missing ({exc}; apt-get install jackd2)'
    return None


class DummyServer:
    """``jackd -n NAME -P 70 -d dummy -r RATE -p PERIOD`` under a unique name, its output in
    ``log``; ready when a client can connect (bounded), :meth:`close` ends it (bounded).
    ``env``: the environment that points JACK clients at it.

    -P 70: the server's SCHED_FIFO priority (its clients' audio threads run a few below), above
    other real-time work on the machine (the default, 10, is below the realtime host's clock)."""

    def __init__(self, log: Path, rate: int = 48000, period: int = 256, ready_s: float = 15.0):
        self.name = f'anc_t{uuid.uuid4().hex[:10]}'
        self.rate, self.period = int(rate), int(period)
        self.env = {'JACK_DEFAULT_SERVER': self.name, 'JACK_NO_START_SERVER': '1'}
        self._log = open(log, 'wb')
        self.proc = subprocess.Popen(['jackd', '-n', self.name, '-P', '70', '-d', 'dummy',
                                      '-r', str(self.rate), '-p', str(self.period), '-C', '2',
                                      '-P', '2'],
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        try:
            self._wait_ready(ready_s)
        except BaseException:
            self.close()
            raise

    def _wait_ready(self, timeout_s: float) -> None:
        import jack

        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f'jackd exited with {self.proc.returncode}')
            try:
                jack.Client('probe', servername=self.name, no_start_server=True).close()
                return
            except jack.JackOpenError:
                time.sleep(0.1)
        raise RuntimeError(f'jackd {self.name} did not come up within {timeout_s} s')

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10.0)
        self._log.close()


def default_path(rate: float, air_s: float = 5e-4, tau_s: float = 5e-4) -> np.ndarray:
    """``air_s`` of pure delay, then exp(−t/``tau_s``), normalised to DC gain 1 (at ``rate``)."""
    n = int(round(rate * (air_s + 10 * tau_s)))
    delay = int(round(rate * air_s))
    h = np.zeros(n)
    h[delay:] = np.exp(-np.arange(n - delay) / (tau_s * rate))
    return h / h.sum()


def _args(argv):
    ap = argparse.ArgumentParser(prog='python -m anc_suite.testing.jackrig', description=__doc__
                                 .split('\n\n')[0])
    ap.add_argument('--server', default='', help="JACK server name ('' = the default)")
    ap.add_argument('--name', default='rig', help='client name (ports <name>:in, <name>:out)')
    ap.add_argument('--ir', default='', help="impulse response file at the server's rate")
    ap.add_argument('--tone-hz', type=float, default=120.0)
    ap.add_argument('--tone-amplitude', type=float, default=0.1, help='full scale')
    ap.add_argument('--noise-std', type=float, default=1e-4, help='full scale rms')
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--seconds', type=float, default=0.0, help='stop after (0 = at a signal)')
    return ap.parse_args(argv)


def main(argv=None) -> int:
    a = _args(argv)
    try:
        import jack
    except (ImportError, OSError) as exc:
        print(f'jackrig: JACK is not available ({exc}): pip install JACK-Client, apt-get install '
              f'jackd2', file=sys.stderr)
        return 1
    try:
        client = jack.Client(a.name, servername=a.server or None, no_start_server=True)
    except jack.JackOpenError as exc:
        print(f'jackrig: cannot connect to JACK server {a.server or "(default)"!r}: {exc}',
              file=sys.stderr)
        return 1
    try:
        rate = float(client.samplerate)
        try:
            h = load_signal('ir', a.ir, 1.0 / rate)[0] if a.ir else default_path(rate)
        except ValueError as exc:
            print(f'jackrig: {exc}', file=sys.stderr)
            return 1
        rig = RigPath(h, rate, a.tone_hz, a.tone_amplitude, a.noise_std, seed=a.seed)
        inp = client.inports.register('in')
        out = client.outports.register('out')
        n = {'cycles': 0, 'xruns': 0}

        def process(frames: int) -> None:
            out.get_array()[:] = rig.process(inp.get_array())
            n['cycles'] += 1

        def xrun(_delay: float) -> None:
            n['xruns'] += 1

        done = threading.Event()
        client.set_process_callback(process)
        client.set_xrun_callback(xrun)
        client.set_shutdown_callback(lambda *_: done.set())
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: done.set())
        client.activate()
        print(f'jackrig: {a.name}:in -> {a.name}:out at {rate:g} Hz, {client.blocksize} frames, '
              f'path {h.size} taps, tone {a.tone_hz:g} Hz x {a.tone_amplitude:g}', flush=True)
        done.wait(a.seconds if a.seconds > 0 else None)
        client.deactivate()
        print(f'jackrig: {n["cycles"]} cycles, {n["xruns"]} xruns', flush=True)
        return 0
    finally:
        client.close()


if __name__ == '__main__':
    sys.exit(main())
