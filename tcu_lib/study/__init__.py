"""The study itself: the experiments of Section V and what the notebooks measure around them.

* :mod:`~tcu_lib.study.experiments`: PI vs linear MPC vs NN-MPC on the test profile, seeds, delays, Table 1;
* :mod:`~tcu_lib.study.metrics`: the costs of Table 1 and solver statistics;
* :mod:`~tcu_lib.study.robustness`: the fault study;
* :mod:`~tcu_lib.study.compare`: open-loop predictions of both models (Fig. 7);
* :mod:`~tcu_lib.study.diagnostics`: whiteness of innovations, prediction errors;
* :mod:`~tcu_lib.study.characterize`: the simulated plant's character, measured by running it;
* :mod:`~tcu_lib.study.upstream`: model files checked against the data they were fitted on;
* the sensitivity study (notebook 07): :mod:`~tcu_lib.study.config` (one experiment, named completely, with a
  stable key), :mod:`~tcu_lib.study.sweep` (runs on Dask, cached), :mod:`~tcu_lib.study.identify` (models per
  condition), :mod:`~tcu_lib.study.stats` (paired bootstrap intervals), :mod:`~tcu_lib.study.sensitivity`
  (the grids, the verdict map, the front).
"""
