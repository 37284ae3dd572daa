"""``python -m fara_gym reproduce`` is ``fara-gym reproduce``."""

import sys

from fara_gym.cli import main

sys.exit(main())
