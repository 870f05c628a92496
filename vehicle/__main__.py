"""``python -m vehicle`` = ``quadsto-vehicle``."""

import sys

from .cli import main

sys.exit(main())
