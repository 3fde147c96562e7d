"""`maslam ports`: list serial ports, USB adapters and running emulators (bridge.discovery finds them)."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from bridge.discovery import format_table, list_ports


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    parser.add_argument("--all", action="store_true", help="also list plain (non-USB) serial ports such as ttyS*")


def run(args: argparse.Namespace) -> int:
    entries = list_ports(include_plain=args.all)
    if args.json:
        print(json.dumps([asdict(e) for e in entries], indent=2))
    elif not entries:
        print("no serial adapters or emulators found (start one with: maslam controller --pty)")
    else:
        print(format_table(entries))
    return 0
