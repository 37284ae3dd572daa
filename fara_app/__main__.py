"""``python -m fara_app reproduce`` is ``fara-gym reproduce``."""

import sys

from fara_app.cli import main

sys.exit(main())
