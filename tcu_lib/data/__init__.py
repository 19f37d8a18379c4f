"""TCU logs and identification data.

* :mod:`~tcu_lib.data.schema`: the columns of a 1 s log (units, meaning);
* :mod:`~tcu_lib.data.logs`: validated loading and atomic saving of 1 s logs;
* :mod:`~tcu_lib.data.resampling`: 1 s logs to 6 s identification data;
* :mod:`~tcu_lib.data.regrid`: logs of real units (jittered time stamps, stalls, percent inputs) onto
  a uniform grid;
* :mod:`~tcu_lib.data.experiments`: the one validator of resampled experiments used by both models;
* :mod:`~tcu_lib.data.dataset`: the identification data set of notebook 01 and its manifest.

The log API is re-exported here: ``from tcu_lib.data import load_log, resample`` (and ``regrid``,
``load_real_log``, ``to_fractions``).
"""

from .logs import load_log, save_log, validate_log
from .regrid import Regridded, load_real_log, regrid, to_fractions
from .resampling import resample
from .schema import REQUIRED, SCHEMA, Column, schema_table

__all__ = ["Column", "SCHEMA", "REQUIRED", "schema_table", "load_log", "validate_log", "save_log", "resample",
           "regrid", "Regridded", "load_real_log", "to_fractions"]
