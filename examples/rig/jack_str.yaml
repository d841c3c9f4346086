# audio_io with the d-step STR on a JACK rig (the simulated one of anc_suite.testing.jackrig, or
# your own speaker and microphone: see docs/rig.md).
#   jackd -P 70 -d dummy -r 48000 -p 256 &  python -m anc_suite.testing.jackrig &
#   anc run audio_io --ros-args --params-file examples/rig/jack_str.yaml
audio_io:
  ros__parameters:
    backend: jack
    server: ''
    # the simulated rig's ports; for a sound card use input_channel / output_channel instead
    input_port: rig:out
    output_port: rig:in
    control_rate: 2000.0
    # calibration: 1 full-scale sample = 1 unit (set Pa/FS and V/FS for your microphone/amplifier)
    y_per_fs: 1.0
    u_per_fs: 1.0
    u_min: -0.5
    u_max: 0.5
    # the actuator's hard limits: fixed at start, a live set is refused
    u_abs_max: 0.5
    slew_max: 500.0
    fade_s: 0.05
    actuation_topic: str/u
    # 1 s of probe noise measures the loop latency and sets the STR's delay; 0.5 s open loop
    probe_s: 1.0
    probe_amplitude: 0.05
    open_loop_s: 0.5
    max_samples: 0
str:
  ros__parameters:
    n: 10
    m: 20
    estimator: rls
    beta1_min: 0.001
    u_min: -0.5
    u_max: 0.5
