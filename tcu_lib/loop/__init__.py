"""The closed loop of the study: everything between the plant and the controller's decision.

* :mod:`~tcu_lib.loop.modulation`: delta modulation of the analog inputs, eq. (1);
* :mod:`~tcu_lib.loop.pi`: the PI controller of eqs. (2)-(3) (data collection and baseline);
* :mod:`~tcu_lib.loop.references`: reference profiles;
* :mod:`~tcu_lib.loop.faults`: fault injection; :mod:`~tcu_lib.loop.monitor`: the plausibility monitor;
* :mod:`~tcu_lib.loop.tick`: one controller tick (the budget, the fallbacks, the monitor's safe input),
  shared by the simulated loop and a live unit;
* :mod:`~tcu_lib.loop.simulate`: the multi-rate closed loop, with the real-time budget and the delay.
"""
