"""The nodes' own parameters: timeouts, topics, ``realtime_priority``, the recorder's settings.

They are not arguments of a core, but they are declared in the same form
(:class:`anc_control.schema.Param`, with ``node=True``) and here, without ROS, so that the nodes
declare them, the configuration check of :func:`anc_compose.simulate` accepts (and ignores)
them and ``docs/parameters.md`` lists them, all from one declaration.
:mod:`anc_compose.registry` puts them together with the cores' schemas, one section per node.
"""
from __future__ import annotations

import math
from typing import Any

from anc_control.schema import Param, Schema

__all__ = ['DIAGNOSTICS_PARAMS', 'RT_PRIORITY', 'OPEN_LOOP', 'STORAGES', 'ROS_PARAMS', 'IDENTIFIER_PARAMS',
           'CONTROLLER_PARAMS', 'DITHER_INPUT_PARAMS', 'DITHER_PARAMS', 'realtime_priority',
           'plant_params', 'recorder_params', 'audio_io_params']

#: default SCHED_FIFO priority of the console scripts in the real-time loop
RT_PRIORITY = 10

#: ``actuation_topic`` value of an open-loop plant (u = 0, no controller waited for)
OPEN_LOOP = 'none'

#: the recorder's storage plugins
STORAGES = ('mcap', 'sqlite3')

#: rclpy declares it in every node: valid in every section, declared by no node of ours
ROS_PARAMS = Schema({
    'use_sim_time': Param(False, kind=bool, node=True, doc="rclpy's own: take the time from /clock"),
})


def _node(default: Any, lo: float = -math.inf, hi: float = math.inf, **kwargs: Any) -> Param:
    return Param(default, lo, hi, node=True, **kwargs)


def realtime_priority(what: str) -> Param:
    """The ``realtime_priority`` of a console script whose real-time threads are ``what``."""
    return _node(RT_PRIORITY, 0, 99, kind=int, unit='1', read_only=True,
                 doc=f"console script only: SCHED_FIFO priority of the process's threads {what}; "
                     '0 = normal scheduling (needs CAP_SYS_NICE, else logged and normal)')


def plant_params(plants, actuation_topics) -> Schema:
    """The plant node's own parameters (``plants``: the plant names; ``actuation_topics``: the
    topics a controller publishes its u on, the first one the default)."""
    return Schema({
        'plant': _node(plants[0], kind=str, choices=tuple(plants), read_only=True,
                       doc='which plant to simulate'),
        'mode': _node('lockstep', kind=str, choices=('lockstep', 'realtime'), read_only=True,
                      doc='lockstep: wait for u(k) before advancing (deterministic); realtime: tick '
                          'on the wall clock at the sample rate, zero-order hold of the latest u'),
        'actuation_topic': _node(actuation_topics[0], kind=str,
                                 choices=(*actuation_topics, OPEN_LOOP),
                                 doc='topic whose u drives the plant: the live controller swap (at '
                                     'the next sample boundary); none: open loop, u = 0 without '
                                     'waiting (uncontrolled reference runs)'),
        'actuation_timeout_s': _node(1.0, 1e-6, 3600.0, unit='s',
                                     doc='seconds without u(k) after which u = 0 is applied'),
        'max_samples': _node(10000, 0, math.inf, kind=int, unit='samples',
                             doc='samples to run, then stop (0 = until shut down)'),
        'start_delay_s': _node(5.0, 0.0, 3600.0, unit='s',
                               doc='before y(0), wait at most this long for a publisher on '
                                   'actuation_topic and a subscriber on plant/y; u(0) may take '
                                   'this long too (realtime: the sample clock starts when u(0) '
                                   'arrived, or after this long)'),
        'wait_for_subscribers': _node(0, 0, 1000, kind=int, unit='1', read_only=True,
                                      doc='before y(0), also wait (at most start_delay_s) until '
                                          'plant/y has this many matched subscribers, the '
                                          'controller included (2: the controller and a recorder '
                                          'started first; a short run can otherwise end before '
                                          'discovery has matched the recorder); 0 or 1: the '
                                          'controller alone'),
        'resend_period_s': _node(0.05, 1e-4, 60.0, unit='s',
                                 doc='lockstep: re-send y(k) while u(k) is missing, every this '
                                     'many seconds; realtime: the same for y(0) before the clock '
                                     'starts'),
        'realtime_priority': realtime_priority('in mode realtime (the sample clock); lockstep '
                                               'ignores it'),
        'host_controllers': _node([], kind=list, item=str, read_only=True,
                                  doc='realtime_host only: the controller nodes composed into the '
                                      "plant's sample clock (the registry's names; empty: the one "
                                      'of actuation_topic)'),
        'host_frame_s': _node(0.01, 1e-4, 1.0, unit='s', read_only=True,
                              doc='realtime_host only: the sample topics go out in frames of this '
                                  'many seconds (rounded to samples)'),
        'cpu_affinity': _node(-1, -1, 1023, kind=int, unit='1', read_only=True,
                              doc='realtime_host only: pin the process to this CPU (-1: no pinning)'),
        'lock_memory': _node(True, kind=bool, read_only=True,
                             doc='realtime_host only: mlockall the process (needs CAP_IPC_LOCK or '
                                 'a memlock limit, else logged)'),
    }, label='plant')


#: the identifier node's own parameters
IDENTIFIER_PARAMS = Schema({
    'scheme': _node('A', kind=str, choices=('A', 'B', 'C'),
                    doc='model input: A applied u; B dither only; C dither, with the response to '
                        'pdc/c removed; a change resets the estimator'),
    'publish_every': _node(1, 1, 1_000_000, kind=int, unit='samples',
                           doc='publish identifier/model every this many samples'),
    'input_timeout_s': _node(0.5, 1e-3, 3600.0, unit='s',
                             doc='seconds to wait for a dither or pdc/c sample before using 0'),
    'intake_period_s': _node(0.0, 0.0, 1.0, unit='s', read_only=True,
                             doc='0: one executor callback per plant/y and plant/u message; > 0: '
                                 'take them in batches on this period (two dispatches per sample '
                                 'less), only where no controller waits for each model'),
}, label='identifier')

#: the own parameters of every controller node (the split form's model input, the real-time
#: priority)
CONTROLLER_PARAMS = Schema({
    'model_source': _node('internal', kind=str, choices=('internal', 'topic'),
                          doc='where the plant model comes from: internal (own estimator) or '
                              'topic (identifier/model, the split form)'),
    'model_every': _node(1, 1, 1_000_000, kind=int, unit='samples',
                         doc="split form: the model of sample k is awaited when k % model_every "
                             "== 0 (= the identifier's publish_every)"),
    'model_fallback': _node('hold', kind=str, choices=('hold', 'internal'),
                            doc='split form, when the identifier stops: hold the last model, or '
                                'the own estimator started from it'),
    'input_timeout_s': _node(0.5, 1e-3, 3600.0, unit='s',
                             doc='seconds to wait for an awaited model or dither sample before '
                                 "the fallback (keep it below the plant's actuation_timeout_s)"),
    'realtime_priority': realtime_priority('(y(k) in → u(k) out within one sample period in a '
                                           'realtime loop)'),
    'skip_late_u': _node(False, kind=bool, read_only=True,
                         doc='a plant in mode realtime in another process: do not publish a u(k) '
                             'whose successor y(k+1) has already arrived (the plant has moved on: '
                             'that u is late anyway), so a controller that fell behind catches '
                             'up; counted in skipped_late_u (true: y and u are taken at each y, '
                             'see SampleConsumer.setup_inputs). Keep false in lockstep (the '
                             "plant tracks a non-driving controller's progress by its u)"),
    'on_new_run': _node('reset', kind=str, choices=('reset', 'follow'),
                        doc='when a new plant run begins (plant/y back at k = 0 after later '
                            'samples): reset (a fresh core from the current parameters, as '
                            'at start) or follow (keep the learned state and go on with the new '
                            'run); logged either way'),
})

#: the own parameter of a controller that takes the dither δ(k)
DITHER_INPUT_PARAMS = Schema({
    'dither_source': _node('topic', kind=str, choices=('topic', 'internal'),
                           doc="where δ(k) comes from: topic (dither/delta, the dither node) or "
                               "internal (the core's own generator)"),
})

#: the dither node's own parameters
DITHER_PARAMS = Schema({
    'frame_size': _node(100, 1, 1_000_000, kind=int, unit='samples',
                        doc='samples per dither/delta message'),
    'lookahead': _node(2, 1, 1000, kind=int, unit='frames',
                       doc='frames published ahead of the plant'),
}, label='dither')


def recorder_params(topics, plants) -> Schema:
    """The recorder node's parameters (``topics``: the default list; ``plants``: the names)."""
    ro = {'read_only': True}
    return Schema({
        'topics': _node(list(topics), kind=list, item=str, **ro,
                        doc='topics to record (std_msgs/msg/Float64MultiArray; relative names '
                            'resolve against the node namespace)'),
        'output': _node('', kind=str, **ro,
                        doc="bag directory to create ('' = anc_bag_<UTC timestamp> here); missing "
                            'parents are created; an existing path is replaced only with '
                            'overwrite and when it is a bag'),
        'overwrite': _node(False, kind=bool, **ro, doc='replace an existing bag at output'),
        'storage': _node('mcap', kind=str, choices=STORAGES, **ro, doc='storage plugin'),
        'split_every_s': _node(0.5, 0.05, 3600.0, unit='s',
                               doc='close the open bag segment and start a new one every this '
                                   'long (crash safety: a kill loses at most one period)'),
        'fsync': _node(False, kind=bool, **ro,
                       doc='fsync each closed segment and metadata rewrite'),
        'sample_period_s': _node(0.0, 0.0, 3600.0, unit='s', **ro,
                                 doc='sample period dt stored in the bag (0 = unknown)'),
        'period_samples': _node(0, 0, 1_000_000_000, kind=int, unit='samples', **ro,
                                doc='disturbance period stored in the bag, for the peak-to-peak '
                                    'metrics (0 = unknown)'),
        'plant': _node('', kind=str, choices=('', *plants), **ro,
                       doc='simulated plant stored in the bag'),
        'run_id': _node('', kind=str, **ro,
                        doc='label stored in the bag (at most 200 printable characters)'),
        'writer_thread': _node(True, kind=bool, **ro,
                               doc="true: take and write in an own thread; false: from a timer of "
                                   "the node's executor every 5 ms (for a recorder in the process "
                                   'of the graph it records)'),
    }, label='recorder')


def audio_io_params(actuation_topics) -> Schema:
    """The ``audio_io`` adapter's own parameters (``actuation_topics``: the controllers' topics)."""
    ro = {'read_only': True}
    return Schema({
        'backend': _node('jack', kind=str, choices=('jack', 'sounddevice'), **ro,
                         doc='audio API: jack (a JACK client) or sounddevice (PortAudio)'),
        'server': _node('', kind=str, **ro,
                        doc="jack: the JACK server's name ('' = the default server, or "
                            '$JACK_DEFAULT_SERVER)'),
        'client_name': _node('anc_audio_io', kind=str, **ro,
                             doc='jack: the client name (its ports are <name>:in and <name>:out)'),
        'device': _node('', kind=str, **ro,
                        doc="sounddevice: the PortAudio device (a name or an index; '' = the "
                            'default device)'),
        'blocksize': _node(256, 16, 65536, kind=int, unit='frames', **ro,
                           doc='sounddevice: frames per callback (jack: the server sets it)'),
        'input_channel': _node(1, 0, 1024, kind=int, unit='1', **ro,
                               doc='the error sensor: capture channel number (1 = the first; 0 = '
                                   'none, connect input_port instead or by hand)'),
        'output_channel': _node(1, 0, 1024, kind=int, unit='1', **ro,
                                doc='the actuator: playback channel number (1 = the first; 0 = '
                                    'none, connect output_port instead or by hand)'),
        'input_port': _node('', kind=str, **ro,
                            doc="jack: a port to connect to the adapter's input instead of the "
                                "capture channel (e.g. rig:out; '' = use input_channel)"),
        'output_port': _node('', kind=str, **ro,
                             doc="jack: a port to connect the adapter's output to instead of the "
                                 "playback channel (e.g. rig:in; '' = use output_channel)"),
        'actuation_topic': _node(actuation_topics[0], kind=str,
                                 choices=(*actuation_topics, OPEN_LOOP),
                                 doc='the hosted controller that drives u (live, at a sample '
                                     'boundary); none: u = 0'),
        'host_controllers': _node([], kind=list, item=str, **ro,
                                  doc="the controller nodes composed into the adapter's process "
                                      '(the registry names; empty: the one of actuation_topic)'),
        'host_frame_s': _node(0.01, 1e-4, 1.0, unit='s', **ro,
                              doc='the sample topics go out in frames of this many seconds'),
        'probe_s': _node(0.0, 0.0, 3600.0, unit='s', **ro,
                         doc='first, this long: u = white noise U(±probe_amplitude) to measure '
                             'the loop latency (0 = no probe)'),
        'probe_amplitude': _node(0.05, 0.0, 1e9, lo_open=True, unit='u units', **ro,
                                 doc='amplitude of the latency probe'),
        'probe_sets_delay': _node(True, kind=bool, **ro,
                                  doc="after the probe, set the hosted controllers' delay "
                                      'parameter (where they have one) to the measured latency'),
        'open_loop_s': _node(0.0, 0.0, 3600.0, unit='s', **ro,
                             doc='after the probe, this long with u = 0 (the uncontrolled '
                                 'level), then the controller drives'),
        'max_samples': _node(0, 0, math.inf, kind=int, unit='samples',
                             doc='control samples to run, then fade u to 0 and stop (0 = until '
                                 'shut down)'),
        'start_delay_s': _node(5.0, 0.0, 3600.0, unit='s', **ro,
                               doc='before k = 0, wait at most this long for a subscriber on '
                                   'plant/y (and on every stream as many; a recorder started '
                                   'first gets index 0)'),
    }, label='audio_io')

#: every node's /diagnostics period (anc_suite.ros.diagnostics publishes it)
DIAGNOSTICS_PARAMS = Schema({
    'diagnostics_period_s': Param(1.0, 0.0, 3600.0, unit='s', node=True, read_only=True,
                                  doc='period of the /diagnostics status of this node (ROS '
                                      'convention: 1 s); 0 = none'),
})
