# The 4 speakers x 4 microphones room under the multichannel FxLMS in the realtime host, with
# the settings of scripts/room4x4_seeds.py (docs/multichannel.md). From the repository root:
#
#   realtime_host --ros-args --params-file examples/room/room4x4_host.yaml
#
# (mode realtime: the sample clock at 2 kHz; mode lockstep: as fast as it goes, the samples of
# anc_compose.simulate_multichannel). The paths are relative to the directory it runs in.
plant:
  ros__parameters:
    plant: fir
    secondary_path: examples/room/room4x4_secondary.npy
    primary_path: examples/room/room4x4_primary.npy
    dt: 0.0005
    disturbance_frequency_hz: 120.0
    noise_std: 0.005
    u_min: -5.0
    u_max: 5.0
    seed: 1
    mode: realtime
    actuation_topic: fxlms/u
    max_samples: 40000
fxlms:
  ros__parameters:
    model_taps: 255
    model_mu: 0.2
    model_mu_after: 0.005
    notch_radius: 0.99
    dither_amplitude: 0.05
    adapt_after: 16000
    mu: 0.02
    fir_length: 4
    tone_probe: 0.05
    seed: 2
