"""The targets of ``anc bench``: what each measures, from which cases, and whether a run met
it (:func:`evaluate_targets`)."""
from __future__ import annotations

__all__ = ['TARGETS', 'evaluate_targets']

#: id, description, how to compute the value from {name: case}, comparison, threshold
TARGETS = [
    ('rls-200-us', 'rls-200 <= 15 us per update', ('rls-200', 'us_per_sample'), '<=', 15.0),
    ('rls-200-vs-padasip', 'rls-200 >= 40x faster than padasip-rls-200',
     ('ratio', 'padasip-rls-200', 'rls-200'), '>=', 40.0),
    ('rls-200-vs-numpy-naive', 'rls-200 >= 4x faster than numpy-naive-rls-200',
     ('ratio', 'numpy-naive-rls-200', 'rls-200'), '>=', 4.0),
    ('str-duct-rls-us', 'str-duct-rls <= 30 us per sample', ('str-duct-rls', 'us_per_sample'), '<=', 30.0),
    ('pdc-duct-us', 'pdc-duct <= 60 us per sample', ('pdc-duct', 'us_per_sample'), '<=', 60.0),
    ('simulate-isolator-str-kernels-ratio', 'simulate of the isolator STR >= 5x faster with the '
     'compiled kernels than with ANC_KERNELS=python', ('simulate-isolator-str-kernels',
                                                        'ratio_vs_python'), '>=', 5.0),
    ('simulate-duct-pdc-B-kernels-ratio', 'simulate of the duct PDC-B >= 5x faster with the '
     'compiled kernels than with ANC_KERNELS=python', ('simulate-duct-pdc-B-kernels',
                                                      'ratio_vs_python'), '>=', 5.0),
    ('simulate-kernels-identical', 'simulate with the compiled kernels gives the samples of '
     'ANC_KERNELS=python', ('all', 'simulate-', 'outputs_identical'), '>=', 1.0),
    ('kernels-jit-measured', 'kernels-jit: first-call compile time measured and reported',
     ('kernels-jit', 'first_call_compile_s'), 'measured', None),
    ('graph-rate', 'graph-isolator-str >= 8000 samples/s',
     ('graph-isolator-str', 'samples_per_s'), '>=', 8000.0),
    ('graph-vs-pingpong', 'graph-isolator-str >= 0.2 x rclpy-pingpong round trips/s',
     ('rate_ratio', 'graph-isolator-str', 'rclpy-pingpong'), '>=', 0.2),
    ('realtime-2khz-late', 'realtime-2khz late fraction <= 0.5 %',
     ('realtime-2khz', 'late_fraction'), '<=', 0.005),
    ('realtime-3khz-measured', 'realtime-3khz late fraction measured and reported',
     ('realtime-3khz', 'late_fraction'), 'measured', None),
    ('realtime-host-duct-str-3khz-late', 'realtime-host-duct-str-3khz late fraction <= 0.1 %',
     ('realtime-host-duct-str-3khz', 'late_fraction'), '<=', 0.001),
    ('realtime-host-duct-str-3khz-latency', 'realtime-host-duct-str-3khz y->u latency p99 <= 100 us',
     ('realtime-host-duct-str-3khz', 'u_latency_p99_us'), '<=', 100.0),
    ('realtime-host-magnetostrictive-str-2khz-late',
     'realtime-host-magnetostrictive-str-2khz late fraction <= 0.1 %',
     ('realtime-host-magnetostrictive-str-2khz', 'late_fraction'), '<=', 0.001),
    ('realtime-host-duct-pdc-3khz-late', 'realtime-host-duct-pdc-3khz late fraction <= 0.1 %',
     ('realtime-host-duct-pdc-3khz', 'late_fraction'), '<=', 0.001),
    ('realtime-host-room4x4-2khz-late',
     'realtime-host-room4x4-2khz (the 4 x 4 room, multichannel FxLMS) late fraction <= 0.1 %',
     ('realtime-host-room4x4-2khz', 'late_fraction'), '<=', 0.001),
    ('realtime-host-bags-complete', 'realtime-host-*: the recorder (own process) has every index '
     'of every topic once', ('all', 'realtime-host-', 'bag_complete'), '>=', 1.0),
    ('realtime-host-swap-late', 'realtime-host-swap: <= 2 late ticks in the 100 ms after each live '
     'swap / retune', ('realtime-host-swap-magnetostrictive-2khz', 'event_late_ticks_max'), '<=', 2.0),
    ('audio-jack-16khz-xruns', 'audio-jack-16khz: 0 xruns (control at the card\'s rate)',
     ('audio-jack-16khz', 'xruns'), '<=', 0.0),
    ('audio-jack-16khz-callback', 'audio-jack-16khz: callback p99 <= 50 % of its period',
     ('audio-jack-16khz', 'callback_p99_of_period'), '<=', 0.5),
    ('audio-jack-16khz-latency', 'audio-jack-16khz: loop latency <= 4 ms',
     ('audio-jack-16khz', 'latency_ms'), '<=', 4.0),
    ('audio-jack-48khz-measured', 'audio-jack-48khz: xruns, callback times and latency reported',
     ('audio-jack-48khz', 'callback_p99_of_period'), 'measured', None),
    ('discovery-median', 'discovery-parameters: a default participant gets and sets a parameter '
     'within 2 s of an executable\'s start (median)', ('discovery-parameters', 'median_s'), '<=', 2.0),
    ('discovery-max', 'discovery-parameters: ... within 5 s (max)',
     ('discovery-parameters', 'max_s'), '<=', 5.0),
    ('first-sample-measured', 'discovery-first-sample: time to the first sample of a four-node '
     'start measured and reported', ('discovery-first-sample', 'median_s'), 'measured', None),
]


def _value(spec, cases: dict) -> float | None:
    def get(name, key):
        v = cases.get(name, {}).get(key)
        return None if v is None else float(v)
    if spec[0] == 'ratio':          # how many times faster: peer µs / ours µs
        a, b = get(spec[1], 'us_per_sample'), get(spec[2], 'us_per_sample')
        return None if a is None or b is None or b <= 0 else a / b
    if spec[0] == 'all':            # every case of a prefix: 1.0 when all have the flag set
        flags = [c.get(spec[2]) for n, c in cases.items() if n.startswith(spec[1])]
        if not flags or any(f is None for f in flags):
            return None
        return 1.0 if all(flags) else 0.0
    if spec[0] == 'rate_ratio':
        a, b = get(spec[1], 'samples_per_s'), get(spec[2], 'round_trips_per_s')
        return None if a is None or b is None or b <= 0 else a / b
    return get(*spec)


def evaluate_targets(case_list: list[dict]) -> list[dict]:
    """Each target with its measured value and ``met`` (None when a case it needs did not run)."""
    cases = {c['name']: c for c in case_list}
    out = []
    for tid, text, spec, op, threshold in TARGETS:
        value = _value(spec, cases)
        if value is None:
            met = None                      # the case did not run (not selected, skipped, error)
        elif op == 'measured':
            met = True
        else:
            assert threshold is not None      # only 'measured' targets have none
            met = bool(value <= threshold if op == '<=' else value >= threshold)
        out.append({'id': tid, 'target': text, 'op': op, 'threshold': threshold,
                    'value': value, 'met': met})
    return out
