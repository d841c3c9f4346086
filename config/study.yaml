# The runs of `anc study`: the paper's comparison (SPEC §6), in the paper's order. Not a node
# parameter file.
#
# Each run: `id`, `plant` (an experiment: config/<plant>.yaml), `controller` (a controller of the
# registry), `architecture` (the paper's figure of the architecture), `paper_db` (the attenuation
# the paper reports), `paper_figure` (the paper's figure of its time response), `overrides`
# (sections on top of the parameter file). Optional: `paper_pp` ([initial, final] peak-to-peak
# the paper reports), `paper_pp_ratio` (the paper's dB is a ratio of peak-to-peak amplitudes: the
# comparison to the paper then uses our peak-to-peak measure), `paper_note` (`{pp_db}`: the dB
# that `paper_pp` implies).
#
# Every controller of the registry with `study_row` adds one run per plant, after that plant's
# runs here, with its section as the parameter file gives it (beyond the paper).
runs:
  - id: isolator/str
    plant: isolator
    controller: str
    architecture: fig1
    paper_db: 40.0
    paper_figure: 7
  - id: isolator/pdc-offline-C
    plant: isolator
    controller: pdc
    architecture: fig2
    paper_db: 4.07
    paper_figure: 8
    overrides: {pdc: {tuning: offline, scheme: C}}
  - id: isolator/pdc-online-A
    plant: isolator
    controller: pdc
    architecture: fig3
    paper_db: 12.58
    paper_figure: 9
    overrides: {pdc: {tuning: online, scheme: A}}
  - id: isolator/pdc-online-B
    plant: isolator
    controller: pdc
    architecture: fig4
    paper_db: 22.16
    paper_figure: 10
    overrides: {pdc: {tuning: online, scheme: B}}
  - id: isolator/pdc-online-C
    plant: isolator
    controller: pdc
    architecture: fig5
    paper_db: 18.56
    paper_figure: 11
    overrides: {pdc: {tuning: online, scheme: C}}
  - id: magnetostrictive/str
    plant: magnetostrictive
    controller: str
    architecture: fig1
    paper_db: 21.2
    paper_figure: 13
    paper_pp: [34.56, 3.0]
    paper_pp_ratio: true
  - id: magnetostrictive/pdc-online-B
    plant: magnetostrictive
    controller: pdc
    architecture: fig4
    paper_db: 5.66
    paper_figure: 14
    overrides: {pdc: {tuning: online, scheme: B}}
    paper_pp: [34.56, 18.0]
    paper_pp_ratio: true
  - id: duct/str
    plant: duct
    controller: str
    architecture: fig1
    paper_db: 32.7
    paper_figure: 16
    paper_pp: [2.25, 0.125]          # 2 x the amplitudes 1.125 -> 0.0625 V
    paper_note: "the paper says 32.7 dB; its amplitudes 1.125 → 0.0625 V imply {pp_db:.1f} dB"
  - id: duct/pdc-online-B
    plant: duct
    controller: pdc
    architecture: fig4
    paper_db: 17.0
    paper_figure: 17
    overrides: {pdc: {tuning: online, scheme: B}}
    paper_pp: [1.72, 0.28]           # 2 x the amplitudes 0.86 -> 0.14 V
    paper_note: "the paper says 17 dB; its amplitudes 0.86 → 0.14 V imply {pp_db:.1f} dB"
