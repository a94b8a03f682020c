"""Target host names at the edge: whether they resolve, said once at start-up (the sockets live here, not in the
pure :mod:`mavform.link.ports`)."""

from __future__ import annotations

import socket
import sys


def unresolved(host: str) -> str | None:
    """Why ``host`` (a name or an address) gives no IPv4 address to send to, in a few words; None if it does.
    The senders look a name up again every :data:`mavform.hostnames.TTL_S` (so a container that appears later
    or moves is followed): one that does not resolve now is worth saying at start-up, not an error."""
    try:
        socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return None


def warn_unresolved(prog: str, targets) -> list[str]:
    """One stderr line per (option, host) of ``targets`` whose host does not resolve (:func:`unresolved`)."""
    lines = []
    for option, host in targets:
        why = unresolved(host)
        if why is not None:
            lines.append(f"{prog}: warning: {option} host {host!r} does not resolve ({why}): nothing sent there "
                         f"arrives until it does")
    for line in lines:
        print(line, file=sys.stderr, flush=True)
    return lines
