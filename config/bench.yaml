# The cases of `anc bench` that run the suite's controllers and hosts (not a node parameter
# file). Each names an experiment (config/<plant>.yaml) and controllers of the registry.
#
#   controllers: one controller step with its estimator, replayed on a recorded closed-loop
#            run: `experiment`, `controller`, `section` (settings on top of its section)
#   simulate: `anc_compose.simulate` of a run, compiled kernels against ANC_KERNELS=python:
#            `experiment`, `controller`, `section`
#   hosts:   `realtime_host` with the recorder in its own process: `experiment`, `controllers`
#            (composed in the host; the first drives the plant), `rate_hz`, `events` (live
#            changes: [fraction of the run, node, parameter, value]; value null: the present
#            value x 2); or `params` (a parameter file, relative to the source tree: a
#            multichannel plant's) in place of `experiment`, with `channels: N` for N x N
#            random paths of the file's length in place of its paths
#   audio:   `audio_io` on a JACK server (dummy driver) at `rate_hz`, `period` frames a
#            callback, the simulated rig between its ports, control at the card's rate: `params`
#            (the adapter's and its controller's parameter file, relative to the source tree)
controllers:
  str-duct: {experiment: duct, controller: str}
  str-duct-rls: {experiment: duct, controller: str, section: {estimator: rls}}
  pdc-duct: {experiment: duct, controller: pdc, section: {tuning: online, scheme: B}}
  str-isolator: {experiment: isolator, controller: str}
  pdc-isolator-B: {experiment: isolator, controller: pdc, section: {tuning: online, scheme: B}}
  str-magnetostrictive: {experiment: magnetostrictive, controller: str}
simulate:
  simulate-isolator-str-kernels: {experiment: isolator, controller: str}
  simulate-duct-pdc-B-kernels: {experiment: duct, controller: pdc, section: {tuning: online, scheme: B}}
  simulate-isolator-pdc-B-kernels: {experiment: isolator, controller: pdc, section: {tuning: online, scheme: B}}
hosts:
  realtime-host-duct-str-3khz: {experiment: duct, controllers: [str], rate_hz: 3000}
  realtime-host-magnetostrictive-str-2khz: {experiment: magnetostrictive, controllers: [str], rate_hz: 2000}
  realtime-host-duct-pdc-3khz: {experiment: duct, controllers: [pdc], rate_hz: 3000}
  realtime-host-swap-magnetostrictive-2khz:
    experiment: magnetostrictive
    controllers: [str, pdc]
    rate_hz: 2000
    events:
      - [0.3, plant, actuation_topic, pdc/u]
      - [0.5, pdc, eta, null]
      - [0.7, plant, actuation_topic, str/u]
      - [0.85, str, forgetting, 0.9995]
  realtime-host-room4x4-2khz: {params: examples/room/room4x4_host.yaml, controllers: [fxlms], rate_hz: 2000}
  realtime-host-8x8-2khz: {params: examples/room/room4x4_host.yaml, controllers: [fxlms], rate_hz: 2000, channels: 8}
audio:
  audio-jack-16khz: {rate_hz: 16000, period: 32, params: examples/rig/jack_str.yaml}
  audio-jack-48khz: {rate_hz: 48000, period: 64, params: examples/rig/jack_str.yaml}
