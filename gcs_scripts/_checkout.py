"""Make the checkout importable: the scripts run as ``gcs_scripts/monitor`` from a checkout as well as next to
an installed ``mavform``. Imported (for this side effect) by the shared modules before any ``mavform`` import."""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
