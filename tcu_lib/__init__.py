"""tcu_lib: the thin library behind the TCU study's notebooks.

The closed loop of the study (:func:`tcu_lib.loop.simulate.run_closed_loop`; protocols in
:mod:`tcu_lib.protocols`)::

    every controller tick (PI: 1 s, MPC: 6 s)                     every second
    ┌───────────────────────────────────────────────────┐        ┌──────────────────────────────────────┐
    │ x = estimator.step(y, u_prev)   state, Sec. IV-C  │   u    │ ud = modulator.step(u)   eq. (1)     │
    │ u = controller.step(x, r)       eqs. (2)-(3) or   │ ─────► │ y  = plant.step(*ud)     the TCU     │
    │                                 (14)-(18)         │ (delay)│                                      │
    └───────────────────────────────────────────────────┘        └──────────────────────────────────────┘
              ▲                                                                   │ y = T_feed (measured)
              └───────────────────────────────────────────────────────────────────┘

Packages, lowest layer first (imports only go down; ``tests/test_layout.py`` checks it):

* shared helpers: :mod:`~tcu_lib.settings` (the paper's settings, defined once), :mod:`~tcu_lib.checks`
  (argument checks), :mod:`~tcu_lib.events` (fallback codes, strict mode), :mod:`~tcu_lib.protocols`
  (plant, estimator, controller), :mod:`~tcu_lib.io` (atomic writes, hashes, provenance),
  :mod:`~tcu_lib.paths`, :mod:`~tcu_lib.plotting`;
* :mod:`tcu_lib.plant`: the simulated TCU (parameters, heat balances, integrators, the unit);
* :mod:`tcu_lib.loop`: delta modulation, PI, references, faults, the closed-loop simulation;
* :mod:`tcu_lib.data`: the log schema, loading, resampling, experiments, the identification data set;
* :mod:`tcu_lib.models`: the linear model of eq. (4) by maximum likelihood and the NNARX of eqs. (6)-(13);
* :mod:`tcu_lib.control`: the economic MPC of Section IV (cost, equilibrium, OCP, estimators, controller);
* :mod:`tcu_lib.study`: the experiments of Section V, metrics, reports, the fault study, model comparison;
* :mod:`~tcu_lib.pipeline`: runs the numbered notebooks (``make paper``).

The physics, the modulation invariant, the estimation method and the NNARX are explained in ``docs/``.
"""

__version__ = "0.1.0"
