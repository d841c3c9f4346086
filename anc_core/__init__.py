"""The ground floor of anc_suite: what the plant cores, the control cores and everything above
share, importing nothing of the suite's own packages.

* :mod:`anc_core.schema` — :class:`~anc_core.schema.Param` / :class:`~anc_core.schema.Schema`,
  the one declaration of every parameter (and the prepared live change of a core);
* :mod:`anc_core.paths` — :func:`~anc_core.paths.config_dir`, where the experiment parameter
  files are;
* :mod:`anc_core.kernels` — the compiled per-sample kernels (numba) with their numpy references
  (``ANC_KERNELS=python`` selects the references).

This ``__init__`` imports nothing: importing a module of the package loads only that module.
"""
