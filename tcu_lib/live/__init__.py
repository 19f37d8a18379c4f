"""Run the study's controllers on a live unit: over OPC UA, or on a TCLab kit (``python -m tcu_lib.live``).

=====================  ==================================================================================
module                 what it holds
=====================  ==================================================================================
:mod:`.unit`           the :class:`~.unit.Unit` protocol every transport implements, readings, commands
:mod:`.runtime`        :class:`~.runtime.LiveRun`: the closed loop on a unit, its safety and its log
:mod:`.control`        the study's controller tick, computation delay and delta modulator (eq. 1)
:mod:`.controllers`    the study's controllers and monitor from the model files; the PRBS; profiles
:mod:`.livelog`        the live log in the study's log schema (an identification data set)
:mod:`.opcua_unit`     :class:`~.opcua_unit.OpcUaUnit`: a unit over OPC UA (encrypted, authenticated)
:mod:`.tclab_unit`     :class:`~.tclab_unit.TCLabUnit`: the TCLab kit or ``tclab``'s emulator
:mod:`.nodemap`        the node map (TOML): role -> NodeId of a unit
:mod:`.nodes`          the served unit's address space (EUROMAP 82.1 browse names and ours)
:mod:`.sim`            the simulated unit with its own safety (heartbeat watchdog, interlock)
:mod:`.server`         the simulated unit as an OPC UA server (``serve-sim``)
:mod:`.security`       certificates, explicit trust, users and roles
:mod:`.guard`          no session on an unencrypted channel
:mod:`.loopback`       free ports, certificate folders, a server in a thread or a subprocess (tests)
:mod:`.relay`          a TCP relay that drops or slows the link (network faults for tests)
=====================  ==================================================================================

``docs/live.md`` is the user's guide.
"""
