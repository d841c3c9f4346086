"""``anc bag info|analyze|plot <bag>``: inspect recorded bags, compute the study's metrics, plot.

Works on this suite's bags (split or not, mcap or sqlite3) and on any rosbag2 bag with a float
topic named by ``--topic`` (see :mod:`anc_suite.bag.reader` for the types read). The functions
:func:`bag_info`, :func:`analyze_bag` and :func:`plot_bag` are the Python API behind the commands
(the study uses them); they raise :class:`anc_suite.BagError` / ``ValueError`` for user errors.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

import anc_msgs_py
from anc_compose.registry import actuation_topics
from anc_suite.bag import reader as bag_reader
from anc_suite.bag.writer import BagError

__all__ = ['register', 'bag_info', 'analyze_bag', 'plot_bag', 'period_from_spectrum']

DEFAULT_TOPIC = 'plant/y'


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------

def _clean(obj):
    """JSON-safe copy: NaN/±inf → None, numpy scalars → Python numbers."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _sibling(name: str, rel: str) -> str:
    """The topic ``rel`` (e.g. ``plant/d``) in the namespace of ``name`` (e.g. ``/ns/plant/y``)."""
    parts = name.strip('/').split('/')
    depth = len(rel.strip('/').split('/'))
    ns = '/'.join(parts[:max(0, len(parts) - depth)])
    return '/' + '/'.join(p for p in (ns, rel.strip('/')) if p)


def _find(summary, wanted: str, near: str | None = None) -> str | None:
    """Resolve ``wanted``: first as a sibling of ``near`` (same namespace), then anywhere."""
    if near is not None:
        cand = _sibling(near, wanted)
        if cand in summary.topics:
            return cand
    try:
        return bag_reader.resolve_topic(summary.topics, wanted)
    except KeyError:
        return None


def _require(summary, wanted: str) -> str:
    try:
        return bag_reader.resolve_topic(summary.topics, wanted)
    except KeyError as exc:
        raise BagError(f'{summary.path}: {exc.args[0]}') from None


def period_from_spectrum(x) -> int:
    """Samples per period of the dominant frequency of ``x`` (FFT peak, DC excluded), ≥ 2."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 4:
        return max(1, x.size)
    spec = np.abs(np.fft.rfft(x - x.mean()))
    k = int(np.argmax(spec[1:])) + 1
    return int(max(2, min(x.size, round(x.size / k))))


def _dt(summary, dt):
    if dt is not None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f'--dt must be a finite number > 0 s, got {dt!r}')
        return float(dt), '--dt'
    if summary.dt is not None:
        return summary.dt, 'bag metadata'
    if summary.plant:
        try:
            from anc_plants import make_plant
            return float(make_plant(summary.plant).dt), f'plant {summary.plant}'
        except Exception:  # noqa: BLE001 - unknown plant name in a foreign bag
            pass
    return None, None


def _align(a: bag_reader.Series, b: bag_reader.Series):
    common, ia, ib = np.intersect1d(a.indices, b.indices, assume_unique=True, return_indices=True)
    return common, a.values[ia], b.values[ib]


# --------------------------------------------------------------------------------------------
# info
# --------------------------------------------------------------------------------------------

def held_samples(series: dict, name: str) -> tuple[int, list] | None:
    """Samples of the applied-u topic ``name`` (``…/plant/u``) at which the plant applied u = 0
    and no controller topic in the bag (the registry's: ``str/u``, ``pdc/u`` in the same namespace) has that
    value at that index: the plant timed out and held (e.g. a controller lost, a link down).
    Indices before the first controller sample in the bag are not judged.
    Returns ``(count, first runs [(first, last), …] up to 10)``, or None when ``name`` is not an
    applied-u topic or the bag holds no controller topic beside it."""
    if not name.endswith(anc_msgs_py.TOPICS['u_applied']):
        return None
    from anc_compose.registry import actuation_topics

    ctrl = [series[t] for t in (_sibling(name, rel) for rel in actuation_topics()) if t in series]
    if not ctrl:
        return None
    applied = series[name]
    idx = np.asarray(applied.indices)
    zero = np.asarray(applied.values) == 0.0
    # before the first controller sample in the bag (the recorder joined those topics later)
    # nothing is known: not counted
    firsts = [int(np.asarray(c.indices)[0]) for c in ctrl if c.samples]
    held = zero & (idx >= min(firsts)) if firsts else np.zeros(idx.size, dtype=bool)
    for c in ctrl:
        cidx, cval = np.asarray(c.indices), np.asarray(c.values)
        pos = np.searchsorted(cidx, idx)
        ok = pos < cidx.size
        match = np.zeros(idx.size, dtype=bool)
        match[ok] = (cidx[pos[ok]] == idx[ok]) & (cval[pos[ok]] == 0.0)
        held &= ~match
    ks = idx[held]
    runs: list = []
    for k in ks.tolist():
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    return int(ks.size), [tuple(r) for r in runs[:10]]


def estimate_error(series: dict, name: str, truth: str = 'plant/d',
                   tail: float = 0.1) -> dict | None:
    """How an estimate topic (``pdc/d_hat``) matches its ground truth (``plant/d`` of the same
    namespace) over the last ``tail`` of their common indices: ``error_db`` =
    20·log10(rms(estimate − truth) / rms(truth)) (−∞ dB = exact, 0 dB = as large as the
    truth itself), ``truth_rms``, ``estimate_rms`` and ``compared`` (samples). None when the
    truth is not in the bag or no index is common."""
    est = series.get(name)
    ref = series.get(_sibling(name, truth))
    if est is None or ref is None:
        return None
    return series_error(est, ref, tail)


def series_error(est: bag_reader.Series, ref: bag_reader.Series, tail: float = 0.1) -> dict | None:
    """:func:`estimate_error` of two series already found (estimate, truth)."""
    common, e, d = _align(est, ref)
    if common.size == 0:
        return None
    n = max(1, int(round(tail * common.size)))
    e, d = e[-n:], d[-n:]
    ok = np.isfinite(e) & np.isfinite(d)
    e, d = e[ok], d[ok]
    if e.size == 0:
        return None
    rd = float(np.sqrt(np.mean(d * d)))
    re = float(np.sqrt(np.mean((e - d) ** 2)))
    db = 20.0 * math.log10(re / rd) if rd > 0 and re > 0 else (-math.inf if re == 0 else math.nan)
    return {'error_db': db, 'truth_rms': rd, 'estimate_rms': float(np.sqrt(np.mean(e * e))),
            'compared': int(e.size)}


def bag_info(path, topic: str | None = None) -> dict:
    """Topics, types, message and sample counts, index ranges, gaps, duplicates and rates."""
    summary = bag_reader.open_summary(path)
    wanted = [_require(summary, topic)] if topic else None
    data = bag_reader.read_bag(path, topics=wanted)
    s = data.summary
    dur = s.duration_ns / 1e9
    dt = s.dt
    topics = []
    for name, t in s.topics.items():
        if wanted and name not in wanted:
            continue
        row = {'topic': name, 'type': t.msgtype, 'messages': t.message_count}
        ser = data.series.get(name)
        if ser is not None:
            span = ser.span_ns / 1e9
            row.update({
                'samples': ser.samples, 'labelled': ser.labelled,
                'index_first': ser.index_range[0] if ser.samples else None,
                'index_last': ser.index_range[1] if ser.samples else None,
                'gaps': ser.gaps, 'gap_runs': ser.gap_runs, 'first_gaps': ser.first_gaps,
                'duplicates': ser.duplicates, 'conflicting_duplicates': ser.conflicts,
                'malformed': ser.malformed,
                'rate_recording_hz': ser.samples / span if span > 0 else None,
                'rate_bag_hz': ser.samples / dur if dur > 0 else None,
                'sample_time_s': ser.samples * dt if dt else None,
                # samples 0 … first − 1 are missing: the recording began late (a gap too)
                'late_start': (int(ser.index_range[0]) if ser.samples and ser.index_range[0] > 0
                               else None),
            })
            held = held_samples(data.series, name) if not wanted else None
            if held is not None:
                row['held'], row['first_held'] = held
            if name.endswith('/d_hat'):
                err = estimate_error(data.series, name)
                if err is not None:
                    row['vs_plant_d'] = err
        mod = data.models.get(name)
        if mod is not None:
            last = mod.frames[-1] if mod.frames else None
            row.update({'model_frames': len(mod.frames), 'n': last.n if last else None,
                        'm': last.m if last else None, 'index_last': last.k if last else None})
        if name in data.skipped:
            row['note'] = data.skipped[name]
        topics.append(row)
    return _clean({'bag': str(s.path), 'storage': s.storage, 'files': s.files,
                   'message_count': s.message_count, 'start_ns': s.start_ns,
                   'duration_s': dur, 'dt': dt, 'plant': s.plant, 'custom_data': s.custom,
                   'topics': topics})


def _print_info(info: dict) -> None:
    print(f"bag:       {info['bag']}")
    print(f"storage:   {info['storage']} ({len(info['files'])} file(s))")
    print(f"messages:  {info['message_count']}   duration: {info['duration_s']:.3f} s"
          + (f"   dt: {info['dt']:g} s" if info.get('dt') else '')
          + (f"   plant: {info['plant']}" if info.get('plant') else ''))
    head = f"{'topic':<24} {'type':<32} {'msgs':>8} {'samples':>9} {'first':>8} {'last':>9} " \
           f"{'gaps':>6} {'dups':>5} {'rate rec/s':>11} {'rate bag/s':>11}"
    print(head)
    print('-' * len(head))

    def f(v, fmt='{:d}'):
        return '-' if v is None else fmt.format(v)
    for r in info['topics']:
        if 'model_frames' in r:
            extra = f"  model frames {r['model_frames']} (n={r['n']}, m={r['m']})"
        else:
            extra = ''
        print(f"{r['topic']:<24} {r['type'][-32:]:<32} {r['messages']:>8} {f(r.get('samples')):>9} "
              f"{f(r.get('index_first')):>8} {f(r.get('index_last')):>9} {f(r.get('gaps')):>6} "
              f"{f(r.get('duplicates')):>5} {f(r.get('rate_recording_hz'), '{:.1f}'):>11} "
              f"{f(r.get('rate_bag_hz'), '{:.1f}'):>11}{extra}")
        if r.get('late_start'):
            k0 = r['late_start']
            print(f"{'':<24} LATE START: missing indices 0-{k0 - 1} (the bag begins at k={k0}, "
                  'not at y(0): start the recorder before the plant)')
        if r.get('conflicting_duplicates'):
            print(f"{'':<24} {r['conflicting_duplicates']} of the duplicates carry another value "
                  'than the sample kept (the first): two sources, or a fault')
        if r.get('first_gaps'):
            spans = ', '.join(f'{a}' if a == b else f'{a}-{b}' for a, b in r['first_gaps'])
            print(f"{'':<24} missing indices: {spans}{' …' if r['gap_runs'] > 10 else ''}")
        if r.get('held'):
            spans = ', '.join(f'{a}' if a == b else f'{a}-{b}' for a, b in r['first_held'])
            print(f"{'':<24} held (u = 0, no controller's u applied): {r['held']} samples: {spans}"
                  f"{' …' if len(r['first_held']) >= 10 else ''}")
        if r.get('vs_plant_d'):
            e = r['vs_plant_d']
            print(f"{'':<24} vs plant/d over the last {e['compared']} samples: error "
                  f"{e['error_db']:.1f} dB (rms {e['estimate_rms']:.4g} against "
                  f"{e['truth_rms']:.4g})")
        if r.get('note'):
            print(f"{'':<24} {r['note']}")


# --------------------------------------------------------------------------------------------
# analyze
# --------------------------------------------------------------------------------------------

def _load(path, topic: str, extra=()):
    summary = bag_reader.open_summary(path)
    name = _require(summary, topic)
    others = {}
    for rel in extra:
        found = _find(summary, rel, near=name)
        if found is not None:
            others[rel] = found
    data = bag_reader.read_bag(path, topics=[name, *others.values()])
    return data, name, others


def analyze_bag(path, topic: str = DEFAULT_TOPIC, reference=None, floor=None, dt: float | None = None,
                period_samples: int | None = None, fraction: float = 0.1) -> dict:
    """The study's metrics of a bag (``anc_control.metrics.run_metrics``).

    Parameters
    ----------
    path : str or os.PathLike
        The controlled run's bag.
    topic : str
        Output topic (default ``plant/y``).
    reference : str or os.PathLike, optional
        Bag of the uncontrolled run; its ``topic`` is the reference. Default: ``plant/d`` of the
        same bag (the disturbance-only response the plant publishes).
    floor : str or os.PathLike, optional
        Bag whose ``topic`` is the floor run (noise and dither only) for ``floor_db``.
    dt : float, optional
        Sample period (s, > 0); default from the bag metadata (the recorder's ``sample_period_s``).
    period_samples : int, optional
        Disturbance period in samples (≥ 1); default from the bag metadata (the recorder's
        ``period_samples``), else the reference's spectral peak.
    fraction : float
        Tail fraction in (0, 1] for the attenuation (default 0.1).
    """
    from anc_control.metrics import run_metrics

    data, name, others = _load(path, topic, extra=('plant/d',) if reference is None else ())
    y = data.series[name]
    if y.samples == 0:
        raise BagError(f'{data.summary.path}: topic {name} holds no samples')
    if reference is None:
        if 'plant/d' not in others:
            raise BagError(f'{data.summary.path}: no reference: the bag has no plant/d topic; pass '
                                 f'--reference BAG (an uncontrolled run). The bag has: '
                                 f'{", ".join(data.summary.topics) or "(none)"}')
        ref = data.series[others['plant/d']]
        ref_info = {'source': 'same bag', 'bag': str(data.summary.path), 'topic': ref.topic}
    else:
        rdata, rname, _ = _load(reference, topic)
        ref = rdata.series[rname]
        ref_info = {'source': 'reference bag', 'bag': str(rdata.summary.path), 'topic': rname}
    idx, yv, rv = _align(y, ref)
    if idx.size == 0:
        raise BagError(f'{data.summary.path}: {name} and the reference {ref.topic} share no sample '
                             f'index')
    y_floor = None
    floor_info = None
    if floor is not None:
        fdata, fname, _ = _load(floor, topic)
        fser = fdata.series[fname]
        sel = np.isin(fser.indices, idx)
        y_floor = fser.values[sel] if sel.any() else fser.values
        floor_info = {'bag': str(fdata.summary.path), 'topic': fname}
    dt_value, dt_source = _dt(data.summary, dt)
    if dt_value is None:
        raise ValueError(f'{data.summary.path}: the bag does not record its sample period; pass --dt '
                         f'SECONDS')
    if period_samples is None and data.summary.period_samples:
        period, period_source = data.summary.period_samples, 'bag metadata'
    elif period_samples is None:
        period, period_source = period_from_spectrum(rv), 'reference spectrum peak'
    else:
        if isinstance(period_samples, bool) or int(period_samples) != period_samples or period_samples < 1:
            raise ValueError(f'--period-samples must be an integer >= 1, got {period_samples!r}')
        period, period_source = int(period_samples), '--period-samples'
    metrics = run_metrics(rv, yv, y_floor, dt_value, period, fraction=fraction)
    if floor is None:
        metrics['floor_db'] = None
    out = {
        'bag': str(data.summary.path), 'topic': name, 'reference': ref_info, 'floor': floor_info,
        'dt': dt_value, 'dt_source': dt_source, 'period_samples': period, 'period_source': period_source,
        'tail_fraction': fraction,
        'index_first': int(idx[0]), 'index_last': int(idx[-1]),
        'gaps': y.gaps, 'duplicates': y.duplicates, 'conflicting_duplicates': y.conflicts,
        'malformed': y.malformed, 'reference_gaps': ref.gaps, 'aligned_samples': int(idx.size),
        **metrics,
    }
    return _clean(out)


def _conflicting(res: dict) -> str:
    """', N of them with another value' when a duplicate sample differs from the one kept (a
    re-send carries the same value; another value is another source or a fault)."""
    n = res.get('conflicting_duplicates') or 0
    return f', {n} of them with another value' if n else ''


def _print_analysis(res: dict) -> None:
    def f(v, fmt):
        return 'null' if v is None else fmt.format(v)
    rows = [
        ('bag', res['bag']), ('topic', res['topic']),
        ('reference', f"{res['reference']['topic']} ({res['reference']['source']}: "
                      f"{res['reference']['bag']})"),
        ('floor', res['floor']['bag'] if res['floor'] else 'null (no --floor BAG)'),
        ('dt', f"{res['dt']:g} s ({res['dt_source']})"),
        ('period', f"{res['period_samples']} samples ({res['period_source']})"),
        ('samples', f"{res['samples']} (indices {res['index_first']}..{res['index_last']}, "
                    f"gaps {res['gaps']}, duplicates {res['duplicates']}"
                    f"{_conflicting(res)})"),
        ('attenuation_db', f(res['attenuation_db'], '{:.2f} dB')),
        ('pp_initial', f(res['pp_initial'], '{:.6g}')),
        ('pp_final', f(res['pp_final'], '{:.6g}')),
        ('convergence_s', f(res['convergence_s'], '{:.4g} s')),
        ('floor_db', f(res['floor_db'], '{:.2f} dB')),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f'{k:<{width}}  {v}')


# --------------------------------------------------------------------------------------------
# plot
# --------------------------------------------------------------------------------------------

def _true_response(plant: str | None, f):
    if not plant:
        return None
    try:
        from anc_plants import make_plant
        p = make_plant(plant)
        return p.frequency_response(f) if hasattr(p, 'frequency_response') else None
    except Exception:  # noqa: BLE001 - no ground truth for this plant
        return None


#: the realtime host's per-tick timing topics (µs): lateness, y → u latency
TIMING_TOPICS = ('plant/tick_lateness_us', 'plant/u_latency_us')


def _plot_timing(data, others: dict, dt: float | None, out: Path, bagname: str):
    """``timing_histograms.png`` when the bag holds the host's timing topics (else None)."""
    from anc_suite.bag import plots

    names = [others.get(t) for t in TIMING_TOPICS]
    if None in names or any(n not in data.series or not data.series[n].samples for n in names):
        return None
    late, lat = (data.series[n].values for n in names)
    return plots.plot_timing_histograms(
        late, lat, out / 'timing_histograms.png', period_us=dt * 1e6 if dt else None,
        title=f'{bagname}: sample clock timing (realtime host)')


def _plot_fair_spectrum(data, others, y, ref, ref_label, scale, dt_value, period, out: Path,
                        bagname: str, ref_is_bag: bool):
    """``spectrum.png``: before = the uncontrolled reference (a reference bag's y, else
    plant/d, the disturbance's response without the sensor noise, said so), after = the
    controlled y over the second half of the last stretch one controller drove (its
    converged tail, not a mix of controllers and of the transient); both the same length."""
    from anc_suite.bag import plots

    span = driven_span(data, others)
    if span is not None:
        rel, a, b = span
        tail0 = a + (b - a + 1) // 2
        who = rel.split('/')[0].upper()
    else:
        tail0, b, who = int(y.indices[0]) + y.samples // 2, int(y.indices[-1]), 'controlled'
    after = y.dense(tail0, b + 1)
    after = after[np.isfinite(after)]
    n = after.size
    if ref_is_bag:
        before = ref.values[-n:] if ref.samples >= n else ref.values
    else:
        before = ref.dense(tail0, b + 1)
        before = before[np.isfinite(before)]
    note = '' if ref_is_bag else ' (no sensor noise; --reference BAG: a recorded uncontrolled run)'
    unit = 's' if dt_value else 'samples'
    t0, t1 = tail0 * scale, b * scale
    nperseg = int(min(n, max(256, 8 * int(period or 1))))
    return plots.plot_spectrum(
        {f'before: {ref_label}{note}': before,
         f'after: {who} y, {t0:.6g}–{t1:.6g} {unit} (second half of its drive)': after},
        scale, out / 'spectrum.png', freq_unit='Hz' if dt_value else 'cycles/sample',
        nperseg=nperseg if n >= 8 else None,
        title=f'{bagname}: output spectrum (Welch), uncontrolled vs one controller')


def _plot_model(data, others: dict, dt_value, scale: float, out: Path, bagname: str):
    """``model_response.png`` when the bag holds identifier/model (else None)."""
    from anc_suite.bag import plots

    mtopic = others.get('identifier/model')
    if mtopic and mtopic in data.models and data.models[mtopic].frames:
        last = data.models[mtopic].frames[-1]
        f = np.geomspace(0.5e-3 / scale, 0.5 / scale, 800)      # log grid: resolves low resonances
        responses = {f'identified (n={last.n}, m={last.m}, k={last.k})':
                     plots.model_frequency_response(last.theta, last.n, last.m, f, scale)}
        true = _true_response(data.summary.plant, f) if dt_value else None
        if true is not None:
            responses = {f'true plant ({data.summary.plant})': true, **responses}
        return plots.plot_model_response(
            f, responses, out / 'model_response.png', freq_unit='Hz' if dt_value else 'cycles/sample',
            title=f'{bagname}: u→y frequency response')
    return None


#: the controllers' u topics a bag may hold (which one drove the plant is read from plant/u):
#: the registry's
CONTROL_TOPICS = actuation_topics()


def driven_span(data, others: dict) -> tuple[str, int, int] | None:
    """(controller topic, first, last index) of the last stretch in which one controller's u
    was the applied u (plant/u equal to it, or at the same actuator limit), or None."""
    if 'plant/u' not in others or others['plant/u'] not in data.series:
        return None
    ua = data.series[others['plant/u']]
    if not ua.samples:
        return None
    umax = float(np.nanmax(np.abs(ua.values)))
    best = None
    for rel in CONTROL_TOPICS:
        name = others.get(rel)
        if name is None or name not in data.series or not data.series[name].samples:
            continue
        idx, a, c = _align(ua, data.series[name])
        same = np.isclose(a, c, rtol=1e-9, atol=1e-12) | (
            (np.abs(a) >= umax * (1 - 1e-12)) & (np.sign(a) == np.sign(c)) & (np.abs(c) >= np.abs(a)))
        if not same.any():
            continue
        # the last run of consecutive matching samples
        end = int(np.flatnonzero(same)[-1])
        miss = np.flatnonzero(~same[:end + 1])
        start = int(miss[-1]) + 1 if miss.size else 0
        span = (rel, int(idx[start]), int(idx[end]))
        if best is None or span[2] > best[2] or (span[2] == best[2] and span[1] < best[1]):
            best = span
    return best


def plot_bag(path, out, topic: str = DEFAULT_TOPIC, reference=None, dt: float | None = None,
             period_samples: int | None = None) -> list[Path]:
    """Write the bag's figures as PNGs into ``out``; returns their paths.

    ``time_response.png`` (reference vs controlled y, and u), ``running_attenuation.png``,
    ``spectrum.png`` (Welch, before/after) and, when the bag holds ``identifier/model``,
    ``model_response.png`` (identified model vs the true plant's response when the plant is known)
    and, when the bag holds the realtime host's timing topics, ``timing_histograms.png`` (tick
    lateness and y → u latency).
    """
    from anc_control.metrics import running_attenuation_db
    from anc_suite.bag import plots

    out = Path(out)
    data, name, others = _load(path, topic, extra=('plant/d', 'plant/u', 'identifier/model',
                                                   *TIMING_TOPICS, *CONTROL_TOPICS))
    y = data.series[name]
    if y.samples == 0:
        raise BagError(f'{data.summary.path}: topic {name} holds no samples')
    if reference is not None:
        rdata, rname, _ = _load(reference, topic)
        ref, ref_label = rdata.series[rname], 'uncontrolled (reference bag)'
    elif 'plant/d' in others:
        ref, ref_label = data.series[others['plant/d']], 'disturbance only (plant/d)'
    else:
        ref, ref_label = None, None
    dt_value, _src = _dt(data.summary, dt)
    tunit = 's' if dt_value else ''
    scale = dt_value or 1.0
    bagname = data.summary.path.name
    written = []
    u = None
    if 'plant/u' in others and others['plant/u'] in data.series:
        user = data.series[others['plant/u']]
        u = np.full(y.samples, np.nan)
        common, iy, iu = np.intersect1d(y.indices, user.indices, assume_unique=True, return_indices=True)
        u[iy] = user.values[iu]
    yref = None
    if ref is not None:
        yref = np.full(y.samples, np.nan)
        common, iy, ir = np.intersect1d(y.indices, ref.indices, assume_unique=True, return_indices=True)
        yref[iy] = ref.values[ir]
    t = y.indices * scale
    written.append(plots.plot_time_response(
        t, y.values, out / 'time_response.png', y_reference=yref, u=u, time_unit=tunit,
        reference_label=ref_label or 'reference', title=f'{bagname}: time response ({name})'))
    if ref is not None:
        _idx, yv, rv = _align(y, ref)
        period = period_samples or data.summary.period_samples or period_from_spectrum(rv)
        window = max(int(period) * 4, yv.size // 100, 1)
        centres, db = running_attenuation_db(rv, yv, window)
        res = None
        if dt_value:
            try:
                res = analyze_bag(path, topic, reference=reference, dt=dt_value, period_samples=period)
            except (BagError, ValueError):
                res = None
        written.append(plots.plot_running_attenuation(
            (centres + _idx[0]) * scale, db, out / 'running_attenuation.png', time_unit=tunit,
            final_db=res['attenuation_db'] if res else None,
            convergence_s=(res['convergence_s'] + _idx[0] * scale) if res and res['convergence_s'] is not None
            else None, title=f'{bagname}: running attenuation ({window}-sample windows)'))
        written.append(_plot_fair_spectrum(data, others, y, ref, ref_label, scale, dt_value,
                                           period, out, bagname, reference is not None))
    else:
        written.append(plots.plot_spectrum(
            {'controlled y': y.values}, scale, out / 'spectrum.png',
            freq_unit='Hz' if dt_value else 'cycles/sample', title=f'{bagname}: output spectrum (Welch)'))
    timing = _plot_timing(data, others, dt_value, out, bagname)
    if timing is not None:
        written.append(timing)
    model = _plot_model(data, others, dt_value, scale, out, bagname)
    if model is not None:
        written.append(model)
    return written


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------

def _write_json(path, obj) -> None:
    from anc_suite.cli import CliError
    try:
        Path(path).write_text(json.dumps(obj, indent=2, allow_nan=False) + '\n', encoding='utf-8')
    except OSError as exc:
        raise CliError(f'cannot write {path}: {exc.strerror or exc}') from None


def _run(args) -> int:
    from anc_suite.cli import CliError

    try:
        if getattr(args, 'channels', False):
            res = _run_channels(args)
        elif args.action == 'info':
            res = bag_info(args.bag, args.topic)
            _print_info(res)
        elif args.action == 'analyze':
            res = analyze_bag(args.bag, args.topic or DEFAULT_TOPIC, reference=args.reference,
                              floor=args.floor, dt=args.dt, period_samples=args.period_samples)
            _print_analysis(res)
        else:
            if not args.out:
                raise CliError('anc bag plot needs --out DIR')
            paths = plot_bag(args.bag, args.out, args.topic or DEFAULT_TOPIC, reference=args.reference,
                             dt=args.dt, period_samples=args.period_samples)
            res = {'bag': str(args.bag), 'figures': [str(p) for p in paths]}
            for p in paths:
                print(p)
    except BagError as exc:
        raise CliError(str(exc)) from None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except BrokenPipeError:                      # `anc bag info BAG | head`
        import os
        import sys
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if args.json:
        _write_json(args.json, res)
    return 0


def register(subparsers) -> None:
    """Add ``anc bag`` to the ``anc`` dispatcher."""
    p = subparsers.add_parser('bag', help='inspect, analyse and plot recorded bags',
                              description='Inspect, analyse (the study metrics) and plot rosbag2 bags.')
    p.add_argument('action', choices=('info', 'analyze', 'plot'))
    p.add_argument('bag', help='bag directory (with metadata.yaml) or a .mcap/.db3 file')
    p.add_argument('--topic', help=f'float topic to use (default {DEFAULT_TOPIC} for analyze/plot; '
                   'info: all topics)')
    p.add_argument('--json', metavar='FILE', help='also write the result as JSON')
    p.add_argument('--out', metavar='DIR', help='plot: directory for the PNG figures')
    p.add_argument('--reference', metavar='BAG', help='uncontrolled run (default: plant/d of the bag)')
    p.add_argument('--floor', metavar='BAG', help='floor run (noise/dither only) for floor_db')
    p.add_argument('--dt', type=float, help='sample period in s (default: from the bag metadata)')
    p.add_argument('--period-samples', type=int, help='disturbance period in samples '
                   '(default: spectral peak of the reference)')
    p.add_argument('--channels', action='store_true',
                   help='a multichannel topic (channels × samples frames): info, analyze and plot '
                        'per channel')
    p.set_defaults(func=_run)


# --------------------------------------------------------------------------------------------
# multichannel topics (frames of channels × samples, anc_msgs_py.codec.encode_channels)
# --------------------------------------------------------------------------------------------

def read_channels(path, topic: str) -> dict:
    """The samples of a multichannel topic: ``{'topic', 'indices' (N,), 'values' (N, C),
    'messages', 'malformed', 'duplicates', 'gaps'}`` sorted by sample index (the first of
    duplicates kept). A single-channel topic reads as one channel; frames whose channel count
    differs from the first frame's are counted malformed."""
    from anc_msgs_py.codec import decode_channels_bytes

    summary = bag_reader.open_summary(path)
    name = _require(summary, topic)
    reader = bag_reader._open_reader(bag_reader._bag_dir(path))
    idx, rows = [], []
    messages = malformed = 0
    channels = None
    try:
        conns = [c for c in reader.connections if c.topic == name]
        for _conn, _stamp, raw in reader.messages(connections=conns):
            messages += 1
            try:
                k0, values = decode_channels_bytes(raw)
            except ValueError:
                malformed += 1
                continue
            if channels is None:
                channels = values.shape[0]
            if values.shape[0] != channels:
                malformed += 1
                continue
            idx.append(np.arange(k0, k0 + values.shape[1], dtype=np.int64))
            rows.append(values.T)
    finally:
        reader.close()
    c = channels or 0
    ix = np.concatenate(idx) if idx else np.zeros(0, np.int64)
    vals = np.vstack(rows) if rows else np.zeros((0, c))
    order = np.argsort(ix, kind='stable')
    ix, vals = ix[order], vals[order]
    keep = np.ones(ix.size, dtype=bool)
    keep[1:] = ix[1:] != ix[:-1]
    dups = int(ix.size - keep.sum())
    ix, vals = ix[keep], vals[keep]
    gaps = int((np.diff(ix) - 1).sum()) if ix.size > 1 else 0
    return {'topic': name, 'indices': ix, 'values': vals, 'messages': messages,
            'malformed': malformed, 'duplicates': dups, 'gaps': gaps}


def channels_info(path, topic: str = DEFAULT_TOPIC) -> dict:
    """Per-channel summary of a multichannel topic: channels, samples, index range, gaps, and
    each channel's RMS."""
    r = read_channels(path, topic)
    v = r['values']
    return _clean({'topic': r['topic'], 'channels': int(v.shape[1]), 'samples': int(v.shape[0]),
                   'messages': r['messages'], 'malformed': r['malformed'],
                   'duplicates': r['duplicates'], 'gaps': r['gaps'],
                   'index_first': int(r['indices'][0]) if v.shape[0] else None,
                   'index_last': int(r['indices'][-1]) if v.shape[0] else None,
                   'rms': [float(np.sqrt(np.mean(v[:, j] ** 2))) for j in range(v.shape[1])]})


def _aligned_channels(path, topic: str, reference_topic: str, reference):
    """``topic`` of the bag and its reference (``reference_topic`` of the bag, or ``topic`` of
    the ``reference`` bag) on their shared sample indices: (y, ref, common indices, y values,
    reference values). BagError when their channels differ or they share no index."""
    y = read_channels(path, topic)
    ref = read_channels(reference, topic) if reference is not None else \
        read_channels(path, reference_topic)
    if y['values'].shape[1] != ref['values'].shape[1]:
        raise BagError(f'{path}: {y["topic"]} has {y["values"].shape[1]} channels, the '
                       f'reference {ref["topic"]} {ref["values"].shape[1]}')
    common, iy, ir = np.intersect1d(y['indices'], ref['indices'], return_indices=True)
    if common.size == 0:
        raise BagError(f'{path}: {y["topic"]} and the reference {ref["topic"]} share no sample '
                       f'index')
    return y, ref, common, y['values'][iy], ref['values'][ir]


def _channel_attenuation(yv, rv, fraction: float) -> list:
    """Each channel's attenuation (dB) over the final ``fraction`` of aligned samples."""
    from anc_control.metrics import attenuation_db

    return [attenuation_db(rv[:, j], yv[:, j], fraction) for j in range(yv.shape[1])]


def analyze_channels(path, topic: str = DEFAULT_TOPIC, reference_topic: str = 'plant/d',
                     reference=None, fraction: float = 0.1) -> dict:
    """Attenuation per channel and overall of a multichannel bag: ``topic`` (the controlled
    sensors) against ``reference_topic`` of the same bag (default ``plant/d``, the
    disturbance-only response) or ``topic`` of the ``reference`` bag (an uncontrolled run),
    over the final ``fraction`` of the shared sample indices: 20·log10(RMS ref / RMS y) per
    channel, and 10·log10 of the summed powers overall."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f'fraction must be in (0, 1], got {fraction!r}')
    y, ref, common, yv, rv = _aligned_channels(path, topic, reference_topic, reference)
    n = max(1, int(round(common.size * fraction)))
    per = _channel_attenuation(yv, rv, fraction)
    p_ref, p_y = float(np.sum(rv[-n:] ** 2)), float(np.sum(yv[-n:] ** 2))
    overall = 10.0 * math.log10(p_ref / p_y) if p_y > 0 and p_ref > 0 else math.nan
    return _clean({'bag': str(path), 'topic': y['topic'], 'reference': ref['topic'],
                   'channels': int(yv.shape[1]), 'aligned_samples': int(common.size),
                   'tail_fraction': fraction, 'attenuation_db': per,
                   'attenuation_overall_db': overall, 'gaps': y['gaps'],
                   'malformed': y['malformed']})


def plot_channels(path, out, topic: str = DEFAULT_TOPIC, reference_topic: str = 'plant/d',
                  reference=None, dt: float | None = None, windows: int = 100) -> dict:
    """``channel_attenuation.png`` in ``out``: the running attenuation of each channel of a
    multichannel ``topic`` against ``reference_topic`` of the bag (or ``topic`` of the
    ``reference`` bag) over ``windows`` windows, and of the summed powers;
    ``{'figures': [path], 'attenuation_db': final per channel}``."""
    from anc_control.metrics import running_attenuation_db
    from anc_suite.bag import plots

    y, _ref, common, yv, rv = _aligned_channels(path, topic, reference_topic, reference)
    window = max(1, common.size // max(1, int(windows)))
    per = [running_attenuation_db(rv[:, j], yv[:, j], window) for j in range(yv.shape[1])]
    centres = per[0][0]
    n = centres.size * window
    overall = 10.0 * np.log10(np.sum(rv[:n] ** 2, axis=1).reshape(-1, window).sum(axis=1)
                              / np.sum(yv[:n] ** 2, axis=1).reshape(-1, window).sum(axis=1))
    summary = bag_reader.open_summary(path)
    dt_value, _src = _dt(summary, dt)
    scale = dt_value or 1.0
    final = _channel_attenuation(yv, rv, 0.1)      # analyze_channels' default tail
    fig = plots.plot_channel_attenuation(
        (common[0] + centres) * scale, np.stack([d for _, d in per], axis=1),
        Path(out) / 'channel_attenuation.png', overall_db=overall, final_db=final,
        time_unit='s' if dt_value else '',
        title=f'{summary.path.name}: running attenuation per channel ({y["topic"]})')
    return {'figures': [str(fig)], 'attenuation_db': final}


def _run_channels(args) -> dict:
    """``anc bag info|analyze --channels``: the per-channel summary or attenuation, printed."""
    from anc_suite.cli import CliError

    topic = args.topic or DEFAULT_TOPIC
    if args.action == 'info':
        res = channels_info(args.bag, topic)
        print(f"topic {res['topic']}: {res['channels']} channels × {res['samples']} samples, "
              f"{res['messages']} messages, gaps {res['gaps']}, duplicates "
              f"{res['duplicates']}, malformed {res['malformed']}")
        for j, v in enumerate(res['rms']):
            print(f'  channel {j}: rms {v:.6g}')
        return res
    if args.action == 'analyze':
        res = analyze_channels(args.bag, topic, reference=args.reference)
        print(f"topic {res['topic']} against {res['reference']}: {res['channels']} channels, "
              f"{res['aligned_samples']} samples, last {res['tail_fraction']:g}")
        for j, v in enumerate(res['attenuation_db']):
            print(f'  channel {j}: attenuation {v:.2f} dB')
        print(f"  overall: {res['attenuation_overall_db']:.2f} dB")
        return res
    if not args.out:
        raise CliError('anc bag plot needs --out DIR')
    res = plot_channels(args.bag, args.out, topic, reference=args.reference, dt=args.dt)
    for f in res['figures']:
        print(f)
    return res
