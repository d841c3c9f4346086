# The README's walk-through in one file: `anc up examples/walkthrough.yaml` (from the repository)
# starts the five processes in the README's order, each once its node is on the graph; Ctrl-C
# stops them all (the plant first, so the recorder gets its last samples). The swap and the
# retunes are then the README's `anc param` commands (or the plant's switch_controller service).
ready_timeout_s: 60
processes:
  - name: dither
    executable: dither_generator
    params_files: [../config/isolator.yaml]
  - name: pdc
    executable: pdc_controller
    params_files: [../config/isolator.yaml]
  - name: str
    executable: str_controller
    params_files: [../config/isolator.yaml]
  - name: recorder
    executable: bag_recorder
    params_files: [../config/isolator.yaml]
    params: {output: bags/swap}
    # the plant starts at once when it sees the PDC: give the recorder's subscriptions a moment
    # to be matched by everyone first
    ready: {node: recorder, delay_s: 1.0}
  - name: plant
    executable: plant_simulator
    params_files: [../config/isolator.yaml]
    params: {actuation_topic: pdc/u, max_samples: 0}
