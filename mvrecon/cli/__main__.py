"""``python -m mvrecon.cli``: the ``mvrecon`` command."""

import sys

from . import main

sys.exit(main())
