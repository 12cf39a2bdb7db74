"""The benchmarks' json files, written whole or not at all (a temp file, then a rename)."""

from __future__ import annotations

import json
import os


def write_json(path: str, result: dict) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as handle:
        json.dump(result, handle, indent=1)
    os.replace(tmp, path)
