"""``python -m hierloc.cli``: the ``hierloc`` command."""

import sys

from hierloc.cli import main

sys.exit(main())
