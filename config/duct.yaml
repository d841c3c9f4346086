# duct experiment (SPEC §6). One section per node, ros__parameters form: usable with
#   plant_simulator --ros-args --params-file config/duct.yaml   (and every other node)
# and in-process with anc_control.simulate('duct').
# Values the paper does not give are our documented choices (see README, "Experiments").
plant:
  ros__parameters:
    plant: duct
    mode: lockstep
    actuation_topic: str/u
    actuation_timeout_s: 1.0
    max_samples: 12000
    seed: 1
identifier:
  ros__parameters:
    algorithm: projection
    n: 50
    m: 150
    scheme: A
    publish_every: 1
str:
  ros__parameters:
    n: 50
    m: 150
    estimator: projection
    model_source: internal
pdc:
  ros__parameters:
    n: 100
    m: 100
    fir_length: 150
    tuning: online
    scheme: B
    model_source: internal
dither:
  ros__parameters:
    amplitude: 0.5
    distribution: uniform
    seed: 7
    frame_size: 100
recorder:
  ros__parameters:
    storage: mcap
    split_every_s: 1.0
