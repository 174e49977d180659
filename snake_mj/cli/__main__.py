"""``python -m snake_mj.cli``: the `snake` command."""

import sys

from snake_mj.cli.main import main

sys.exit(main())
