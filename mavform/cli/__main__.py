"""``python -m mavform.cli``: the same as the ``mavform`` console script."""

import sys

from mavform.cli import main

sys.exit(main())
