"""``mavform keygen``: a MAVLink 2 signing key file (docs/security.md)."""

from __future__ import annotations

import argparse

from mavform.cli.options import add_command
from mavform.keyfile import generate_key, timestamp_path


def add_parser(sub) -> None:
    p = add_command(sub, "keygen", help="write a MAVLink 2 signing key (32 random bytes, mode 0600)",
                    description="Write a MAVLink 2 signing key: 32 random bytes, mode 0600. Give the same file "
                                "to mavform-sitl, mavform supervise and mavform demo with --signing-key; the "
                                "signing timestamp is kept next to it (FILE.ts). See docs/security.md.")
    p.add_argument("--out", metavar="FILE", required=True, help="the key file to create")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(func=run)


def run(ns: argparse.Namespace) -> int:
    path = generate_key(ns.out, overwrite=ns.force)
    print(f"mavform keygen: wrote {path} (32 bytes, mode 0600); timestamp file {timestamp_path(path)}")
    return 0
