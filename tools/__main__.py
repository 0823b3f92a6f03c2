"""``python -m etv_hil.tools``: the ``etv-hil`` command line."""

import sys

from etv_hil.tools.cli import main

sys.exit(main())
