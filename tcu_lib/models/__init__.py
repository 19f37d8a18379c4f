"""The two identified models of the paper: :mod:`~tcu_lib.models.linear` (eq. 4) and
:mod:`~tcu_lib.models.nnarx` (eqs. 6-13). Both read resampled experiments through
:mod:`tcu_lib.data.experiments` and write JSON model files with the SHA-256 of their data.
"""
