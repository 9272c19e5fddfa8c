"""``python -m adapt.cli``: the ``headfit`` command."""

import sys

from adapt.cli import main

sys.exit(main())
