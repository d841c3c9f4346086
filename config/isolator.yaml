# isolator experiment. One section per node, ros__parameters form: usable with
#   plant_simulator --ros-args --params-file config/isolator.yaml   (and every other node)
# and in-process with anc_compose.simulate('isolator').
# Values the paper does not give are our documented choices (see README, "Experiments").
/**/plant:
  ros__parameters:
    plant: isolator
    mode: lockstep
    actuation_topic: str/u
    actuation_timeout_s: 1.0
    max_samples: 10000
    seed: 1
    # first-mode force of unit amplitude on m1 (≈ 9.0 rms at y uncontrolled); sensor noise
    # 0.05 rms ⇒ floor ≈ 45 dB. Actuator force limits ±100: the STR's u rings near the Nyquist
    # rate (it cancels the ZOH sampling zero at ≈ −0.99; u rms ≈ 60, invisible at y) and
    # limits of ±10 would cost ≈ 5 dB.
    disturbance_amplitude: 1.0
    noise_std: 0.05
    u_min: -100.0
    u_max: 100.0
/**/identifier:
  ros__parameters:
    algorithm: rls
    n: 11
    m: 11
    delta: 1000.0
    forgetting: 1.0
    eta: 0.5
    scheme: A
    publish_every: 1
/**/str:
  ros__parameters:
    n: 11
    m: 11
    estimator: rls
    model_source: internal
    # P(-1) = 1000 I, no forgetting (the paper). True b1 = 0.0062 (u→y after one sample), so
    # |b1|_min = 1e-3 > 0 with sign +1; u limits = the actuator's. Measured (seed 1, 10000
    # samples): 40.8 dB, floor 45.2 dB (paper: 40 dB).
    delta: 1000.0
    forgetting: 1.0
    beta1_min: 0.001
    beta1_sign: 1
    u_min: -100.0
    u_max: 100.0
/**/pdc:
  ros__parameters:
    n: 11
    m: 11
    fir_length: 150
    tuning: online
    scheme: B
    model_source: internal
    # Our choices. The regression is prewhitened by a fitted tone notch (the paper-literal
    # equation-error regressor lets the AR part absorb the first-mode disturbance, and schemes
    # B/C then amplify by 18-29 dB), made a pole-zero notch with pole radius 0.9: the FIR notch
    # alone acts as a double differencer over both modes and left the model at 0.11 x the
    # plant's gain at the tone, 48 deg off; with rho = 0.9 scheme B ends within about 10 % and
    # 5 deg (from the steady-state start; from rest the model at the tone ends ~0.5 x, ~55 deg off).
    # FxLMS from rest (docs/experiments.md, scripts/tune_pdc.py, 10 seeds, plant and dither seeds
    # varied together): eta = 3e-7 with the adaptation gate (adapt_gate_deg 30: the weights are
    # held while the model's phase at the tone still moves by more than 30 deg between the model
    # of now and of min(k/2, 2000) samples ago) and the supervisor below gives A/B/C
    # 13.1/19.4/21.2 dB at 20,000 samples, 14.2/20.2/21.3 at 40,000, 0 diverged, no trip (without
    # the supervisor: 13.1/20.0/21.5; its 600-sample level measurement delays the start); without the gate 7e-9 (the steady-start choice) gives
    # B 11.8 dB, still improving. The step is not normalised: normalised FxLMS (eta 0.005) makes
    # the step independent of the model's gain, and scheme A (whose model ends at ~0.1 x the
    # plant's gain) then converges as fast as B, A 20.6 / B 19.9 dB; unnormalised, A's small model
    # gain slows it, as in the paper (A 12.6, B 22.2 dB). Dither U(+-3) as before.
    # P(-1) = 1e4 I (delta has no measurable effect). Offline tuning (Figure 2; used when
    # tuning = offline; it always models with the FIR notch alone, see notch_radius): normalised
    # inverse-model LMS mu = 0.2, Delta = 5 samples, and the copy of Q enters the loop with gain
    # 0.12 (loop_gain, an extension: the plain copy, 1.0, diverges because the dither-only model
    # misses the height of the resonance the disturbance sits on). The offline model stays at
    # ~0.1 x the plant's gain at the tone; with mu = 0.03 the inverse Q's gain at the tone was
    # still rising at 20,000 samples (offline-C 7.1 dB, trend +1.1 dB over the second half,
    # converged 11/20 seeds). Measured with anc_suite.study.run_seed_group, offline-C, seeds
    # 0-19 x 20,000 samples (_overrides('isolator', {'pdc': {tuning: offline, scheme: C, ...}},
    # seed)): mu 0.2 / gain 0.12: 20/20 converged, 0 diverged, 7.0 dB (paired -0.3 dB
    # [-0.56, -0.05] vs 0.03 / 0.15, 7.3 dB); mu 0.2 / 0.13-0.14 and mu 0.3 leave a seed
    # diverged or rising; Delta 2, 15 diverge most seeds. From rest the copy of Q rang at the
    # second mode on 1 seed of 10 (y ~15x the uncontrolled rms, u on its limits, for good); the
    # supervisor (y above its own estimate of the uncontrolled level by 6 dB for 300 samples:
    # fade u to 0, restart from zero weights with the step, here the loop gain, halved) catches
    # it: offline-C 7.6 [5.5, 9.6] dB at 20,000 samples, 7.0 [5.2, 8.9] at 40,000, 0 of 10
    # diverged at both (python scripts/tune_pdc.py --plant isolator --schemes C --set
    # tuning=offline [--samples 40000]). u limits = the actuator's.
    supervisor: true
    supervisor_window: 600
    supervisor_margin_db: 6.0
    supervisor_backoff: 0.5
    eta: 3.0e-7
    adapt_gate_deg: 30.0
    notch_radius: 0.9
    delta: 10000.0
    regressor: prewhitened
    mu_inverse: 0.2
    inverse_normalized: true
    modelling_delay: 5
    loop_gain: 0.12
    u_min: -100.0
    u_max: 100.0
/**/fxlms:
  ros__parameters:
    # Beyond the paper: feedforward FxLMS on the tachometer reference plant/x, the secondary path
    # identified online from its own dither (scheme B; 4/4 = the isolator's true order). The
    # dither is the core's (dither_source: internal), U(+-0.3): the PDC's U(+-3) of the dither
    # node would set the floor at 22 dB. notch_radius 0.99: 0.9 notches out the resonance the
    # tone sits on (model 0.9 x the gain, 70 deg off: diverged); 0.99 leaves the model's phase
    # at the tone within ~14 deg of the plant's. Measured (plant seed 1, 20,000 samples, the
    # supervisor below on): 39.3 dB, floor 40.6 dB (plant seed 2: 38.7 dB; without the
    # supervisor 39.8 and 39.0; dither U(+-0.5): 36.4 dB, floor 37.2 dB; the true model given,
    # secondary_model: given: 35.6 dB at U(+-0.5); both without the supervisor), with
    #   python -c "from anc_compose.simulate import simulate; print(simulate({'experiment':
    #   'isolator', 'controller': 'fxlms', 'samples': 20000}).metrics)"
    # (plant: {seed: s} and fxlms: {...} overrides in that dict for the other cells)
    model_source: internal
    dither_source: internal
    secondary_model: online
    fir_length: 16
    mu: 0.01
    normalized: true
    adapt_after: 500
    model_n: 4
    model_m: 4
    notch_radius: 0.99
    dither_amplitude: 0.3
    seed: 11
    u_min: -100.0
    u_max: 100.0
    # The supervisor (docs/robust.md): y above its own measure of the uncontrolled level by
    # 3 dB for 300 samples fades u to 0 and restarts with the kept W carried through the
    # re-identified model. In make scenarios (10 seeds) the two actuator-reversal rows go from
    # 10 and 10 diverged to 2 and 1; the 1 dB default margin tripped on the second tone of
    # two-tone (8 of 10 diverged against 1).
    supervisor: true
    supervisor_margin_db: 3.0
/**/imc:
  ros__parameters:
    # Beyond the paper: feedback IMC-FxLMS (one sensor): d^ = y - S^[u] regenerated with the
    # secondary-path model, FxLMS on d^ (16 taps, normalised mu 0.01), no dither: a given model needs
    # none (the FxLMS section's U(+-0.3) costs it 4.5 dB). The model is given: the plant's own transfer function
    #   python scripts/imc_secondary_path.py isolator --true
    # (a fit of a white-noise run is 2.7x low at the tone, which sits far below fs on the
    # resonance: IMC needs the model's gain within a factor of two there). Measured (the file's
    # plant seed, 20,000 samples): 44.5 dB, floor 45.2 dB, with
    #   python -c "from anc_compose.simulate import simulate; print(simulate({'experiment':
    #   'isolator', 'controller': 'imc', 'samples': 20000}).metrics)"
    model_source: internal
    dither_source: internal
    secondary_model: given
    model_n: 4
    model_m: 4
    model_theta: [3.948243865, -5.862246557, 3.879577444, -0.9656054163, 0.006180265878, -0.006195562684, -0.006042257477, 0.006088218656]
    dither_amplitude: 0.0
    seed: 11
    u_min: -100.0
    u_max: 100.0
/**/dither:
  ros__parameters:
    # U(±3): picked with eta from the sweep (docs/sweep/README.md). A smaller dither lowers the
    # floor (U(±2): 25.6 dB expected) but is also the identification signal of schemes B/C, and
    # at U(±2) 2 of 10 seeds diverge; U(±3): expected floor 22.1 dB, no seed diverged.
    amplitude: 3.0
    distribution: uniform
    seed: 7
    frame_size: 100
/**/recorder:
  ros__parameters:
    storage: mcap
    # a SIGKILL loses at most the open segment: 0.5 s keeps "at most the last second" with margin
    # (measured 0.23-0.55 s lost; 1.0 s lost 1.05 s once under load)
    split_every_s: 0.5
