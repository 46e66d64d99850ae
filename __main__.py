"""``python -m latenthuman``: the command-line entry."""

import sys

from .cli import main

sys.exit(main())
