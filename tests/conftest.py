"""Test-suite settings: strict mode on, so that a programming error in the closed loop fails the test.

``TCU_STRICT=1`` (:mod:`tcu_lib.events`) is set before any test runs; the notebooks that ``test_notebooks``
executes inherit it through the environment of their kernel.
"""

import os

os.environ["TCU_STRICT"] = "1"
