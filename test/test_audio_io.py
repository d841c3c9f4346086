"""The ``audio_io`` adapter end to end through a real JACK server (``jackd -d dummy``): a JACK
"rig" client (anc_suite.testing.jackrig: a FIR path plus a 120 Hz tone) between the adapter's
output and input, the d-step STR hosted in the adapter's process at the latency its probe
measured, a recorder in another process; plus the clear errors (bad channel, missing server, bad
rig file) and the refused live set of the actuator's hard limits.

Skips, saying why, when jackd, libjack or the JACK-Client package are missing (.ci/run installs
jackd2 and libportaudio2 where apt-get exists)."""
from __future__ import annotations

import re
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from anc_suite.testing import console_fixture  # noqa: F401  (the console fixture)
from anc_suite.testing.jackrig import DummyServer, jack_missing

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / 'examples' / 'rig' / 'jack_str.yaml'
FS_CARD, PERIOD, FS = 48000, 256, 2000.0
U_ABS_MAX, SLEW_MAX = 0.5, 500.0           # the params file's hard limits
MODULE = 'anc_suite.nodes.audio_io'

pytestmark = [pytest.mark.ros,
              pytest.mark.skipif(jack_missing() is not None, reason=str(jack_missing()))]


@pytest.fixture
def jackd(tmp_path):
    server = DummyServer(tmp_path / 'jackd.log', FS_CARD, PERIOD)
    try:
        yield server
    finally:
        server.close()


def _adapter(console, jack, *params, rig=True):
    args = console.ros_args(*params, params_file=console.params_file(PARAMS))
    if not rig:
        args += ['-p', "input_port:=''", '-p', "output_port:=''"]
    return console.start('audio_io', *args, env=jack.env, module=MODULE)


def _report(text: str) -> dict:
    m = re.search(r'audio_io: (\d+) samples .* (\d+) xruns \(at k = (\[.*?\]); \d+ before k = '
                  r'0\); clipped: \|u\| (\d+), slew (\d+), soft (\d+), output (\d+); faults (\d+); '
                  r'loop latency (\d+|not measured)', text)
    assert m, text[-3000:]
    g = m.groups()
    keys = ('samples', 'xruns', 'clipped_abs', 'clipped_slew', 'clipped_soft', 'clipped_output',
            'faults')
    out: dict = {k: int(v) for k, v in zip(keys, (*g[:2], *g[3:8]), strict=True)}
    out['xrun_at'] = [int(v) for v in re.findall(r'\d+', g[2])]
    out['latency'] = None if g[8] == 'not measured' else int(g[8])
    return out


def _wait_for_line(proc, text: str, timeout_s: float) -> None:
    """Wait (bounded) until ``proc`` has printed ``text``; fail with its output if it exits or
    the time runs out first."""
    end = time.monotonic() + timeout_s
    while text not in proc.output():
        assert proc.poll() is None and time.monotonic() < end, proc.output()[-2000:]
        time.sleep(0.05)


def _run_rig(console, jackd, tmp_path, seconds: float, probe_s: float, open_s: float):
    """The rig, the recorder and the adapter for ``seconds`` (probe, open loop, control); a
    live set of the hard limit while it runs. Returns (adapter report, bag series, set output,
    adapter output)."""
    from anc_suite import bag as bagio

    n = int(seconds * FS)
    rig = console.start('jackrig', '--server', jackd.name, env=jackd.env,
                        module='anc_suite.testing.jackrig')
    _wait_for_line(rig, ' -> ', 30.0)        # its ports exist: the adapter connects to them
    rec = console.start('bag_recorder', *console.ros_args(
        f'output:={tmp_path / "bag"}', 'topics:=[plant/y, plant/u, str/u]'))
    ada = _adapter(console, jackd, f'max_samples:={n}', 'start_delay_s:=60.0',
                   f'probe_s:={probe_s}', f'open_loop_s:={open_s}')
    # once the node is up (its first log line), the set looks for it for up to 10 s
    end = time.monotonic() + 60.0
    while 'frames per block' not in ada.output() and ada.poll() is None \
            and time.monotonic() < end:
        time.sleep(0.1)
    anc = console.start('anc', 'param', 'set', console.node('audio_io'), 'u_abs_max', '5.0')
    assert ada.wait(seconds + 90.0) == 0, ada.output()[-3000:]
    set_out = f'rc={anc.wait(60.0)} {anc.output()}'
    assert 'Trying to set a read-only parameter' in set_out, set_out
    assert rec.interrupt(30.0) == 0, rec.output()[-2000:]
    assert rig.interrupt(10.0) == 0, rig.output()[-2000:]
    series = bagio.read_bag(tmp_path / 'bag').series
    return _report(ada.output()), series, set_out, ada.output()


def _check_run(console, report, series, set_out, n, probe_s, open_s, max_stalls=0):
    ns = console.namespace
    for topic in ('plant/y', 'plant/u', 'str/u'):
        s = series[f'{ns}/{topic}']
        idx = np.asarray(s.indices)
        assert s.gaps == 0 and idx.size == n and idx[0] == 0 and idx[-1] == n - 1, \
            (topic, s.gaps, idx.size, s.first_gaps)
    # JACK tells every client of every xrun: one stall of the graph is several at one sample
    assert report['samples'] == n and len(set(report['xrun_at'])) <= max_stalls, report
    # the live set of a hard limit: refused with rclpy's reason, u never left the limits
    assert set_out.startswith('rc=1') and 'refused u_abs_max=5.0' in set_out, set_out
    u = series[f'{ns}/plant/u'].values
    assert np.max(np.abs(u)) <= U_ABS_MAX
    assert np.max(np.abs(np.diff(u))) <= SLEW_MAX / FS + 1e-12
    y = series[f'{ns}/plant/y'].values
    lat = report['latency']
    assert lat is not None and 10 <= lat <= 30, report
    # the probe, the open loop (the uncontrolled level, after the probe's response died out),
    # then the STR; the last 100 samples are the fade
    before = np.std(y[int((probe_s + 0.05) * FS):int((probe_s + open_s) * FS)])
    after = np.std(y[-int(0.5 * FS):-100])
    return 20 * np.log10(before / after)


def test_str_through_jack_attenuates_the_tone(console, jackd, tmp_path):
    """4 s through jackd's dummy backend (real time): 0.5 s probe, 0.25 s open loop, the d-step
    STR at the measured latency. Measured: latency 16 control samples (8 ms: one 256-frame
    period, the rig's 0.5 ms of air, the filters); 45.4, 37.3, 37.2, 36.6 dB over the last
    0.5 s before the fade (20 s: 52.4 dB)."""
    report, series, set_out, out = _run_rig(console, jackd, tmp_path, 4.0, 0.5, 0.25)
    # at most one stall (xruns at one sample): on this shared 2-core VM, under other sessions'
    # load, 1 run in 7 had one (2 xruns at one sample) while no block took more than 2.5 ms of
    # its 5.3; in another the whole graph was late (jackd's own driver timer 37 µs late, the
    # adapter's callback not yet started). The 20 s run below (make test-slow) must have none
    att = _check_run(console, report, series, set_out, 8000, 0.5, 0.25, max_stalls=1)
    print(f'audio_io through JACK: latency {report["latency"]} samples, {att:.1f} dB, '
          f'{report["xruns"]} xruns')
    assert att >= 20.0, (att, out[-3000:])


@pytest.mark.slow
def test_str_through_jack_20_s_without_xruns(console, jackd, tmp_path):
    """Measured: 3 of 5 runs with 0 xruns (48.6, 52.4, 54.9 dB); the other two had one stall
    each on this shared VM (a 27 ms block; the whole graph late, jackd's driver timer too)."""
    report, series, set_out, out = _run_rig(console, jackd, tmp_path, 20.0, 1.0, 0.5)
    att = _check_run(console, report, series, set_out, 40000, 1.0, 0.5)
    print(f'audio_io through JACK, 20 s: latency {report["latency"]} samples, {att:.1f} dB, '
          f'{report["xruns"]} xruns')
    assert att >= 20.0, (att, out[-3000:])


def test_bad_channels_a_missing_server_and_a_bad_rig_file_exit_1(console, jackd, tmp_path):
    """Each a one-line reason and exit status 1, nothing hangs; alongside, the PortAudio
    backend (sounddevice, PortAudio's JACK host API on the same server) runs 1 s open loop
    and exits 0 (all side by side)."""
    nobody = {'JACK_DEFAULT_SERVER': f'anc_t_none_{uuid.uuid4().hex[:8]}',
              'JACK_NO_START_SERVER': '1'}

    class NoServer:
        env = nobody

    bad = tmp_path / 'h.npy'
    np.save(bad, np.array([0.0, np.nan]))
    cases = {
        'input_channel': (_adapter(console, jackd, 'input_channel:=5', rig=False),
                          r'input_channel 5: the server has 2 capture channel\(s\) '
                          r'\(system:capture_1, system:capture_2\); channels count from 1'),
        'output_channel': (_adapter(console, jackd, 'output_channel:=3', rig=False),
                           r'output_channel 3: the server has 2 playback channel\(s\)'),
        'no server': (_adapter(console, NoServer, rig=False),
                      r"backend jack: cannot connect to JACK server .*jackd -d dummy"),
        'rig file': (console.start('jackrig', '--ir', str(bad), env=jackd.env,
                                   module='anc_suite.testing.jackrig'),
                     r'ir \(.*h\.npy\): is not finite \(sample 1 is nan\)'),
        'sounddevice channel': (_adapter(console, jackd, 'backend:=sounddevice',
                                         'output_channel:=4', rig=False),
                                r"output_channel 4: device 'system' has 2 output channel\(s\)"),
    }
    portaudio = _adapter(console, jackd, 'backend:=sounddevice', 'actuation_topic:=none',
                         'max_samples:=2000', 'start_delay_s:=0.1', 'probe_s:=0.0', rig=False)
    for name, (proc, message) in cases.items():
        assert proc.wait(60.0) == 1, (name, proc.output()[-2000:])
        assert re.search(message, proc.output()), (name, proc.output()[-2000:])
    assert portaudio.wait(60.0) == 0, portaudio.output()[-2000:]
    assert _report(portaudio.output())['samples'] == 2000, portaudio.output()[-2000:]


@pytest.mark.slow
def test_a_lost_server_ends_the_adapter_with_status_1(console, jackd):
    """jackd killed mid-run: the adapter says so and exits 1 (the watchdog sees it within 20 ms)."""
    rig = console.start('jackrig', env=jackd.env, module='anc_suite.testing.jackrig')
    _wait_for_line(rig, ' -> ', 30.0)
    ada = _adapter(console, jackd, 'start_delay_s:=0.1', 'max_samples:=0')
    end = time.monotonic() + 60.0
    while 'latency probe' not in ada.output() and time.monotonic() < end:
        assert ada.poll() is None, ada.output()[-2000:]
        time.sleep(0.1)
    jackd.proc.kill()
    jackd.proc.wait(10.0)
    assert ada.wait(30.0) == 1, ada.output()[-2000:]
    assert 'the JACK server shut down' in ada.output()


def test_the_bench_case_controls_at_the_cards_rate_and_reports_its_figures():
    """``anc bench``'s audio-jack-16khz, short: its own JACK server at 16 kHz (32-frame periods),
    the rig, the adapter with the STR at the card's rate (one control sample per frame): the
    exit report's xruns, callback times against the period and the probe's latency, read back;
    the latency is the rig's path and one JACK period at most a few samples off."""
    from anc_bench.audio_cases import run_audio_case

    out = run_audio_case('audio-jack-16khz', 2.0)
    assert out.get('error') is None and out['exit_code'] == 0, out
    assert out['control_rate_hz'] == 16000.0 and out['samples'] >= 2 * 16000
    assert out['period_us'] == pytest.approx(2000.0)
    assert 0.0 < out['callback_p50_us'] <= out['callback_p99_us'] <= out['callback_max_us']
    # one period (32 frames) and the rig's 0.5 ms of air (8 samples), within a few samples
    assert out['latency_samples'] is not None and 32 <= out['latency_samples'] <= 48, out
    print(f'audio-jack-16khz (2 s): {out["xruns"]} xruns, callback p50 '
          f'{out["callback_p50_us"]:.0f} us p99 {out["callback_p99_us"]:.0f} us of '
          f'{out["period_us"]:.0f}, latency {out["latency_ms"]:.2f} ms')

