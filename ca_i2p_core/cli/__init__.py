"""The library's subcommands of ``ca-i2p`` (build-pairs, train, eval, register, bench), one module a
subcommand, each with ``add_arguments(parser)`` and ``run(args) -> int``. The entry point that
dispatches to them, and to the bag and node commands above the library, is ``ca_i2p.cli``."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def write_json(path: str, data: dict, command: str) -> bool:
    """Write ``data`` as JSON; on failure print why (the caller exits 2) instead of a traceback."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(data, indent=2))
    except OSError as err:
        print(f"ca-i2p {command}: --json {path}: cannot write: {err.strerror or err}", file=sys.stderr)
        return False
    return True
