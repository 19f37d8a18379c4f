"""``python -m tcu_lib.book``: see :mod:`tcu_lib.book`."""

import sys

from . import main

sys.exit(main())
