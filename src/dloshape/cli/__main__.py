"""``python -m dloshape.cli``: the ``dloshape`` console script."""

import sys

from dloshape.cli.main import main

sys.exit(main())
