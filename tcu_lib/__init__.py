"""tcu_lib: the thin library behind the TCU study's notebooks.

The closed loop of the study, as the notebooks run it (one module per concept of the paper)::

    r ──► controller.step(r, y) ──u──► DeltaModulator.step(u) ──ũ──► TCUPlant.step(ũ_heat, ũ_cool) ──► y
           (PI every 1 s,              (eq. 1, every 1 s)            (physics, every 1 s)
            MPC every 6 s)                                                                │
           ▲                                                                              │
           └──────────────────────────────── T_feed (measured) ◄──────────────────────────┘

Modules: :mod:`~tcu_lib.plant` (simulated TCU), :mod:`~tcu_lib.modulation` (delta modulation),
:mod:`~tcu_lib.pi` (PI, eqs. 2-3), :mod:`~tcu_lib.simulate` (multi-rate closed loop), :mod:`~tcu_lib.data`
(log schema, validation, resampling), :mod:`~tcu_lib.references` (reference profiles), :mod:`~tcu_lib.io`
(atomic writes, hashes), :mod:`~tcu_lib.plotting` (figure style and reproducible output),
:mod:`~tcu_lib.paths` (repository folders).
"""

__version__ = "0.1.0"
