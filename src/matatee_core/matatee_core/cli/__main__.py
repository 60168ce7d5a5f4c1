"""`python -m matatee_core.cli`: the same as the `matatee` command."""

import sys

from matatee_core.cli.main import main

sys.exit(main())
