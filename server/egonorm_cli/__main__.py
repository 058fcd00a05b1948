"""``python -m egonorm_cli ...`` runs the ``egonorm`` command line."""

import sys

from .cli import main

sys.exit(main())
