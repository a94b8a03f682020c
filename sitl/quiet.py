"""Silence JSBSim's ``std::cout`` for a block (the fleet's stdout is the user's).

JSBSim's coordinated-turn trim (``FGTrim::setupTurn``, ``simulation/do_simple_trim`` = 5) writes its target
load factor and turn rate (``1.08652, -0.168381``) to ``std::cout`` unconditionally, whatever ``debug_lvl``:
one line per aircraft on ``mavform-sitl``'s stdout (42 for a 1 + 20 JSBSim fleet and its twins). The Python
bindings (jsbsim 1.3) route ``std::cout`` to Python's ``sys.stdout``, so redirecting that is enough.
"""

from __future__ import annotations

import contextlib
import io


@contextlib.contextmanager
def jsbsim_stdout_silenced():
    """``sys.stdout`` to a discarded buffer inside the block (what JSBSim prints there is dropped)."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield
