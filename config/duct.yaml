# duct experiment. One section per node, ros__parameters form: usable with
#   plant_simulator --ros-args --params-file config/duct.yaml   (and every other node)
# and in-process with anc_compose.simulate('duct').
# Values the paper does not give are our documented choices (see README, "Experiments").
/**/plant:
  ros__parameters:
    plant: duct
    mode: lockstep
    actuation_topic: str/u
    actuation_timeout_s: 1.0
    max_samples: 12000
    seed: 1
    # 120 Hz primary tone of 1 V (the plant's calibration: 1.125 V amplitude at the microphone
    # uncontrolled, as in the paper); microphone noise 0.005 V rms ⇒ floor ≈ 44 dB; DAC limits
    # ±5 V. The 300 Hz smoothing filter is first order: with a 2nd-order one the sampled u→y
    # path has a zero at z ≈ −2.79 (relative degree 3) and the minimum-variance STR of the
    # paper diverges (measured −8 dB for every β1 bound and η tried; see the README, "Plants").
    disturbance_amplitude: 1.0
    noise_std: 0.005
    u_min: -5.0
    u_max: 5.0
    lowpass_order: 1
/**/identifier:
  ros__parameters:
    algorithm: projection
    n: 50
    m: 150
    delta: 1000.0
    forgetting: 1.0
    eta: 0.5
    scheme: A
    publish_every: 1
/**/str:
  ros__parameters:
    n: 50
    m: 150
    estimator: projection
    model_source: internal
    # Projection, eq (18), with the paper's denominator constant 1 and η = 0.5 (0.1 converges
    # more slowly, 1.0 is 0.5 dB worse). True b1 ≈ 0.061 V/V, |b1|_min = 0.01, sign +1; u limits
    # = the DAC's. Measured (seed 1): 12000 samples (4 s) 39.4 dB, floor 44.3 dB; 120000
    # samples 41.4 dB (paper: 32.7 dB, or 25.1 dB from its amplitudes 1.125 → 0.0625 V).
    eta: 0.5
    c: 1.0
    beta1_min: 0.01
    beta1_sign: 1
    u_min: -5.0
    u_max: 5.0
/**/pdc:
  ros__parameters:
    n: 100
    m: 100
    fir_length: 150
    tuning: online
    scheme: B
    model_source: internal
    # FxLMS eta = 1e-6 (y, u in V) with the adaptation gate (adapt_gate_deg 30: the weights are
    # held while the model's phase at the tone still moves by more than 30 deg over
    # min(k/2, 2000) samples); prewhitened RLS, P(-1) = 1e4 I. From rest, 10 seeds (plant and
    # dither seeds varied together, scripts/tune_pdc.py, docs/experiments.md): 5.5 dB at 12,000
    # samples, 11.4 dB at 24,000, 0 diverged at both; eta 2e-6 / 5e-6 with the gate diverge 1 / 3
    # of 10 at 24,000 (the model drifts past 90 deg at the tone while the controller acts). The
    # paper replaced RLS by projection for the microcomputer's speed (its section 6); here the
    # projection estimator (estimator: projection, eta 0.5) leaves the model at 0.22 x the
    # plant's gain and ~80 deg off at 12,000 samples (0.1 dB; 0.4 dB at 24,000), so the PDC
    # keeps RLS.
    # u limits = the DAC's.
    eta: 1.0e-6
    adapt_gate_deg: 30.0
    estimator: rls
    delta: 10000.0
    regressor: prewhitened
    u_min: -5.0
    u_max: 5.0
    # The supervisor (docs/robust.md): y above its own measure of the uncontrolled level by
    # 3 dB for 300 samples fades u to 0 and restarts. It never trips in the study's nominal runs
    # (the samples are those without it, bit for bit); in make scenarios (10 seeds) the two
    # actuator-reversal rows go from 10 and 10 diverged to 5 and 5.
    supervisor: true
    supervisor_margin_db: 3.0
/**/fxlms:
  ros__parameters:
    # Beyond the paper: feedforward FxLMS on plant/x, the upstream reference microphone (node 4),
    # which also hears the secondary speaker (the plant's reference_feedback, on by default).
    # Online (dither, scheme B) secondary-path model, the defaults otherwise (4/4 model,
    # notch_radius 0.99, normalised mu 0.01, 16 taps), its own dither U(+-0.03); the feedback
    # neutralisation identified online too (128 taps of u -> x), and the tone tracker
    # (tone_track, 256-sample blocks: the path measured at the tone, a reversed speaker followed;
    # docs/robust.md). Measured over seeds 1-10, the plant's and every dither's shifted together
    # (20,000 samples, docs/feedforward/duct.json, docs/results.md): 36.1 dB [35.1, 37.1], the
    # lowest seed 33.7; without the neutralisation 31.4 [30.7, 32.2]; with the offline model of
    # the feedback path (feedback_model: given) 36.6 [36.2, 37.1]. Command:
    #   python -m anc_suite.study.feedforward --seeds 10 --workers 2 --json docs/feedforward/duct.json
    model_source: internal
    dither_source: internal
    secondary_model: online
    dither_amplitude: 0.03
    seed: 11
    u_min: -5.0
    u_max: 5.0
    feedback_model: online
    feedback_taps: 128
    tone_track: true
    tone_track_block: 256
    tone_track_jump: keep
/**/imc:
  ros__parameters:
    # Beyond the paper: feedback IMC-FxLMS with the error microphone alone (no reference
    # microphone): d^ = y - S^[u] regenerated with the secondary-path model, FxLMS on d^ (16 taps,
    # normalised mu 0.01), no dither: a given model needs none (the FxLMS
    # section's U(+-0.03) costs it 4.6 dB). The model is given,
    # fitted (8/8 ARX) to an open-loop run with the disturbance off and a white U(+-0.5)
    # actuation (at 120 Hz: 1.32 at -62 deg, plant 0.94 at -101 deg):
    #   python scripts/imc_secondary_path.py duct --n 8 --m 8 --amplitude 0.5
    # (online, identified from a U(+-0.03) dither like the FxLMS, 4/4: 21.1 dB). Measured (the
    # file's plant seed, 20,000 samples): 43.9 dB, floor 44.2 dB, with
    #   python -c "from anc_compose.simulate import simulate; print(simulate({'experiment':
    #   'duct', 'controller': 'imc', 'samples': 20000}).metrics)"
    model_source: internal
    dither_source: internal
    secondary_model: given
    model_n: 8
    model_m: 8
    model_theta: [1.588135785, -0.7979950498, 0.1450316679, -0.0001393140194, 0.002238892767, -0.01765633512, 0.06432018969, -0.1141066319, 0.06035836315, 0.02919653948, -0.014111694, -0.003420979609, -0.005412689794, -0.007315198317, -0.007116896225, -0.009411954206]
    dither_amplitude: 0.0
    seed: 11
    u_min: -5.0
    u_max: 5.0
/**/dither:
  ros__parameters:
    # the paper's U(±0.5 V) (dither floor ≈ 16 dB)
    amplitude: 0.5
    distribution: uniform
    seed: 7
    frame_size: 100
/**/recorder:
  ros__parameters:
    storage: mcap
    # a SIGKILL loses at most the open segment: 0.5 s keeps "at most the last second" with margin
    # (measured 0.23-0.55 s lost; 1.0 s lost 1.05 s once under load)
    split_every_s: 0.5
