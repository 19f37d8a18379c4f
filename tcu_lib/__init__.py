"""tcu_lib: the thin library behind the TCU study's notebooks.

The closed loop of the study, as the notebooks run it (one module per concept of the paper)::

    r ──► controller.step(r, y) ──u──► DeltaModulator.step(u) ──ũ──► TCUPlant.step(ũ_heat, ũ_cool) ──► y
           (PI every 1 s,              (eq. 1, every 1 s)            (physics, every 1 s)
            MPC every 6 s)                                                                │
           ▲                                                                              │
           └──────────────────────────────── T_feed (measured) ◄──────────────────────────┘

Modules, in the order of the study:

* plant and loop: :mod:`~tcu_lib.plant` (simulated TCU), :mod:`~tcu_lib.modulation` (delta modulation, eq. 1),
  :mod:`~tcu_lib.pi` (PI, eqs. 2-3), :mod:`~tcu_lib.simulate` (multi-rate closed loop), :mod:`~tcu_lib.faults`
  (fault injection), :mod:`~tcu_lib.references` (reference profiles), :mod:`~tcu_lib.characterize` (the
  plant's measured character);
* data: :mod:`~tcu_lib.data` (log schema, validation, resampling), :mod:`~tcu_lib.dataset` (the
  identification data set and its manifest);
* models: :mod:`~tcu_lib.linear` (eq. 4 by maximum likelihood, Kalman filter), :mod:`~tcu_lib.nnarx`
  (eqs. 6-13), :mod:`~tcu_lib.compare` (open-loop predictions of both), :mod:`~tcu_lib.diagnostics`
  (residual tests), :mod:`~tcu_lib.upstream` (model files checked against the data they were fitted on);
* control and results: :mod:`~tcu_lib.mpc` (eqs. 14-18), :mod:`~tcu_lib.metrics` (Table 1 costs),
  :mod:`~tcu_lib.experiments` (the comparison of Section V), :mod:`~tcu_lib.robustness` (fault study);
* plumbing: :mod:`~tcu_lib.io` (atomic writes, hashes), :mod:`~tcu_lib.plotting` (style, reproducible
  figures), :mod:`~tcu_lib.paths` (repository folders), :mod:`~tcu_lib.pipeline` (runs the notebooks).
"""

__version__ = "0.1.0"
