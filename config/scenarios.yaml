# Scenarios beyond the paper: named changes of the plant or the disturbance that any
# run selects with the plant parameter `scenario` (plant_simulator, anc_compose.simulate) or
# `anc study --scenario NAME`. Not a node parameter file: one entry per plant of the paper.
#
# Every scenario starts at `onset_s` (the plant parameter `scenario_onset_s` overrides it): the
# first output it changes is y(k0), k0 = round(onset_s / dt); before k0 the run is the nominal
# run, sample for sample. The default onset is the end of the study's nominal run of that plant
# (its controllers have converged; the fixed baseline is frozen there).
#
# Kinds (see anc_plants/scenarios.py):
#   param    `param` follows `path`: [[t, factor], ...], t in s after the onset, factor times
#            the configured value, linear between the points, held after the last; `steps` > 1
#            makes it a staircase of that many equal steps (a slow drift or sweep; the model is
#            rebuilt at each step, not at every sample); `with: [{param, path[, steps]}, ...]`
#            changes further parameters from the same onset, each by factors of its own value
#   two-tone a second tone of `ratio` x the disturbance frequency and `amplitude` x the
#            disturbance amplitude is added to the primary drive (the first tone goes on)
#   narrowband / broadband
#            the tone is replaced by seeded filtered noise of `amplitude` x the tone's rms
#            (narrowband: a 2nd-order resonator at the tone, -3 dB bandwidth `bandwidth` x f;
#            broadband: a Butterworth band-pass of order `order` over `band` = [lo, hi], the
#            plant's control band, in the plant's frequency unit)
# secondary-change: the actuator->sensor path's polarity flips (actuator_polarity 1 -> -1), a
#            180 degree phase change at every frequency, beyond the ~90 degrees of secondary-path
#            phase error that a filtered-x or model-based controller tolerates
# secondary-primary-change: the same flip and, at the same sample, the primary path's gain
#            x 1.5 (+3.5 dB): both paths change at once
# The scenario study (anc study --scenarios).
#   configurations: the rows of its table (their `controller` column), in order: `controller`
#            (the registry's), `section` (settings of its section on top of config/<plant>.yaml),
#            `frozen_of` (it is that configuration frozen at the onset: the difference is the
#            adaptation alone), `judged` (its re-convergence after the jump is checked: back
#            within 3 dB), `doc` (what it is, for the report)
#   settings: per controller of the registry, settings on top of each config/<plant>.yaml
#            section, for the adapting configurations and their frozen copies alike. RLS
#            tracking by covariance resetting on a detected change (reset_threshold 25, the
#            recommended value): with forgetting 1 (the paper) a converged RLS has a small P and
#            barely moves after a change. The STR follows a reversed actuator
#            (beta1_sign_tracking: the law takes the sign its estimate of b1 has had for 20
#            samples; without it the secondary-change rows amplify on every seed).
study:
  configurations:
    str: {controller: str, judged: true, doc: adapts throughout}
    pdc-B: {controller: pdc, section: {tuning: online, scheme: B}, judged: true,
            doc: 'online, dither scheme B; adapts throughout'}
    fixed: {controller: pdc, section: {tuning: online, scheme: B}, frozen_of: pdc-B,
            doc: 'the PDC-B frozen at the end of its nominal run (freeze: plant model, disturbance
              model and FIR weights held)'}
    fixed-str: {controller: str, frozen_of: str, doc: the STR frozen likewise}
    str-ct: {controller: str, section: {tracking: constant_trace, estimator: rls},
             doc: 'the STR with the constant-trace RLS (tracking: constant_trace; on the duct
               the RLS in place of its file''s projection estimator)'}
    fxlms: {controller: fxlms, doc: feedforward FxLMS on plant/x; adapts throughout}
    imc: {controller: imc, doc: 'feedback IMC-FxLMS on y alone (its secondary-path model as the
           file gives it: measured offline, not adapted); W adapts throughout'}
  settings:
    str: {reset_threshold: 25.0, beta1_sign_tracking: true}
    pdc: {reset_threshold: 25.0}
isolator:
  onset_s: 1000.0          # 20000 samples (dt = 0.05 time units)
  after_s: 250.0           # the study's segment after the change: 5000 samples
  jump: {kind: param, param: k1, path: [[0.0, 0.8]]}
  drift: {kind: param, param: k1, path: [[0.0, 1.0], [250.0, 0.8]], steps: 25}
  freq-step: {kind: param, param: disturbance_frequency_hz, path: [[0.0, 1.1]]}
  sweep: {kind: param, param: disturbance_frequency_hz,
          path: [[0.0, 1.0], [125.0, 1.15], [250.0, 0.85]], steps: 60}
  # the second tone at the second mode (0.396 / 0.143 cycles per time unit)
  two-tone: {kind: two-tone, ratio: 2.77, amplitude: 1.0}
  narrowband: {kind: narrowband, bandwidth: 0.05, amplitude: 1.0}
  broadband: {kind: broadband, band: [0.05, 0.6], order: 4, amplitude: 1.0}
  # the actuator force reversed; with it the disturbance force on m1 x 1.5
  secondary-change: {kind: param, param: actuator_polarity, path: [[0.0, -1.0]]}
  secondary-primary-change: {kind: param, param: actuator_polarity, path: [[0.0, -1.0]],
                             with: [{param: disturbance_amplitude, path: [[0.0, 1.5]]}]}
duct:
  onset_s: 4.0             # 12000 samples (fs = 3 kHz)
  after_s: 1.0             # 3000 samples
  # +3 % sound speed, about +10 degC (c = 331.3 + 0.606 T m/s)
  jump: {kind: param, param: sound_speed_m_per_s, path: [[0.0, 1.03]]}
  drift: {kind: param, param: sound_speed_m_per_s, path: [[0.0, 1.0], [1.0, 1.03]], steps: 25}
  freq-step: {kind: param, param: disturbance_frequency_hz, path: [[0.0, 1.1]]}
  sweep: {kind: param, param: disturbance_frequency_hz,
          path: [[0.0, 1.0], [0.5, 1.15], [1.0, 0.85]], steps: 60}
  two-tone: {kind: two-tone, ratio: 2.0, amplitude: 1.0}
  narrowband: {kind: narrowband, bandwidth: 0.05, amplitude: 1.0}
  broadband: {kind: broadband, band: [50.0, 400.0], order: 4, amplitude: 1.0}
  # the secondary speaker's leads reversed; with it the primary speaker's gain x 1.5 (with the
  # default upstream reference microphone the reference hears that change too: the tone's level
  # at both microphones; with reference_sensor tachometer it is the primary path's gain)
  secondary-change: {kind: param, param: actuator_polarity, path: [[0.0, -1.0]]}
  secondary-primary-change: {kind: param, param: actuator_polarity, path: [[0.0, -1.0]],
                             with: [{param: primary_gain_pa_per_v, path: [[0.0, 1.5]]}]}
magnetostrictive:
  onset_s: 5.0             # 10000 samples (fs = 2 kHz)
  after_s: 1.25            # 2500 samples
  # a bias-point change: the upper (control) actuator's free-strain gain -20 %
  jump: {kind: param, param: gain_upper_um_per_v, path: [[0.0, 0.8]]}
  drift: {kind: param, param: gain_upper_um_per_v, path: [[0.0, 1.0], [1.25, 0.8]], steps: 25}
  freq-step: {kind: param, param: disturbance_frequency_hz, path: [[0.0, 1.1]]}
  sweep: {kind: param, param: disturbance_frequency_hz,
          path: [[0.0, 1.0], [0.625, 1.15], [1.25, 0.85]], steps: 60}
  two-tone: {kind: two-tone, ratio: 2.0, amplitude: 1.0}
  narrowband: {kind: narrowband, bandwidth: 0.05, amplitude: 1.0}
  broadband: {kind: broadband, band: [20.0, 400.0], order: 4, amplitude: 1.0}
  # the upper actuator's gain sign reversed; with it the lower (disturbance) actuator's gain x 1.5
  secondary-change: {kind: param, param: actuator_polarity, path: [[0.0, -1.0]]}
  secondary-primary-change: {kind: param, param: actuator_polarity, path: [[0.0, -1.0]],
                             with: [{param: gain_lower_um_per_v, path: [[0.0, 1.5]]}]}
