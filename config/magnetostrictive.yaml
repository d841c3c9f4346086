# magnetostrictive experiment. One section per node, ros__parameters form: usable with
#   plant_simulator --ros-args --params-file config/magnetostrictive.yaml   (and every other node)
# and in-process with anc_compose.simulate('magnetostrictive').
# Values the paper does not give are our documented choices (see README, "Experiments").
/**/plant:
  ros__parameters:
    plant: magnetostrictive
    mode: lockstep
    actuation_topic: str/u
    actuation_timeout_s: 1.0
    max_samples: 10000
    seed: 1
    # 60 Hz field drive of 4 V on the lower actuator (the plant's calibration: 34.56 um p-p at
    # the top uncontrolled, as in the paper); displacement-sensor noise 0.02 um rms ⇒ floor
    # ≈ 56 dB; amplifier limits ±10 V on u.
    disturbance_amplitude: 4.0
    noise_std: 0.02
    u_min: -10.0
    u_max: 10.0
/**/identifier:
  ros__parameters:
    algorithm: rls
    n: 1
    m: 31
    delta: 1000.0
    forgetting: 1.0
    eta: 0.5
    scheme: A
    publish_every: 1
/**/str:
  ros__parameters:
    n: 1
    m: 31
    estimator: rls
    model_source: internal
    # P(-1) = 1000 I, no forgetting (the paper). True b1 ≈ 2.40 um/V (linear part of the
    # hysteretic actuator), so |b1|_min = 0.1 with sign +1; u limits = the amplifier's.
    # Measured (seed 1): 10000 samples (5 s) 48.2 dB, floor 55.9 dB; 100000 samples 48.9 dB
    # (paper: 21.2 dB; the simulated stack has no unmodelled experimental effects).
    delta: 1000.0
    forgetting: 1.0
    beta1_min: 0.1
    beta1_sign: 1
    u_min: -10.0
    u_max: 10.0
/**/pdc:
  ros__parameters:
    n: 1
    m: 31
    fir_length: 60
    tuning: online
    scheme: B
    model_source: internal
    # FxLMS η = 1e-7 (y in µm, u in V); prewhitened RLS, P(-1) = 1e4 I; the FxLMS weights are
    # held for the first 1000 samples (0.5 s) while the 32-parameter model settles
    # (adapt_after, an extension: without it 1 seed in 3 diverged). From rest, 10 seeds (plant
    # and dither seeds varied together, scripts/tune_pdc.py): 14.6 dB [14.5, 14.8] at 10,000
    # samples, 14.8 dB at 20,000, 0 diverged. u limits = the amplifier's.
    eta: 1.0e-7
    delta: 10000.0
    regressor: prewhitened
    adapt_after: 1000
    u_min: -10.0
    u_max: 10.0
/**/fxlms:
  ros__parameters:
    # Beyond the paper: feedforward FxLMS on plant/x with the online (dither, scheme B) model,
    # the defaults otherwise (4/4 model, notch_radius 0.99, normalised mu 0.01, 16 taps); its
    # own dither U(+-0.1), smaller than the dither node's. Measured (the file's plant seed,
    # 20,000 samples): 32.2 dB, floor 38.1 dB (U(+-0.3), dither seed 0: 24.8 dB, floor 28.3), with
    #   python -c "from anc_compose.simulate import simulate; print(simulate({'experiment':
    #   'magnetostrictive', 'controller': 'fxlms', 'samples': 20000}).metrics)"
    model_source: internal
    dither_source: internal
    secondary_model: online
    dither_amplitude: 0.1
    seed: 11
    u_min: -10.0
    u_max: 10.0
/**/imc:
  ros__parameters:
    # Beyond the paper: feedback IMC-FxLMS (one sensor): d^ = y - S^[u] regenerated with the
    # secondary-path model, FxLMS on d^ (16 taps, normalised mu 0.01), no dither: a given model needs
    # none (the FxLMS section's U(+-0.1) costs it 14.4 dB). The model is given, fitted (4/4 ARX) to an open-loop run with the
    # disturbance off and a white U(+-5) actuation (at 60 Hz: 4.72 at -11.7 deg, plant 4.88 at
    # -10.4 deg):
    #   python scripts/imc_secondary_path.py magnetostrictive --amplitude 5
    # Measured (the file's plant seed, 20,000 samples): 48.6 dB, floor 56.0 dB, with
    #   python -c "from anc_compose.simulate import simulate; print(simulate({'experiment':
    #   'magnetostrictive', 'controller': 'imc', 'samples': 20000}).metrics)"
    model_source: internal
    dither_source: internal
    secondary_model: given
    model_n: 4
    model_m: 4
    model_theta: [1.487809906, -1.253263337, 0.4845227212, -0.05446442574, 2.116415577, -0.3804968178, -0.05678303039, -0.1306724649]
    dither_amplitude: 0.0
    seed: 11
    u_min: -10.0
    u_max: 10.0
/**/dither:
  ros__parameters:
    # the paper's U(±1 V) (dither floor ≈ 17 dB)
    amplitude: 1.0
    distribution: uniform
    seed: 7
    frame_size: 100
/**/recorder:
  ros__parameters:
    storage: mcap
    # a SIGKILL loses at most the open segment: 0.5 s keeps "at most the last second" with margin
    # (measured 0.23-0.55 s lost; 1.0 s lost 1.05 s once under load)
    split_every_s: 0.5
