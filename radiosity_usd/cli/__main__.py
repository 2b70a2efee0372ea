"""``python -m radiosity_usd.cli``: the command line."""

import sys

from . import main

sys.exit(main())
