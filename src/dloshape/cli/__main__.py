"""``python -m dloshape.cli``: the ``dloshape`` console script."""

import sys

from dloshape.cli.parser import main

sys.exit(main())
