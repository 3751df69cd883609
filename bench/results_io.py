"""A benchmark's JSON, written atomically with the machine that ran it.

Each benchmark prints ``table(result)`` from the dict it writes, and ``bench/report.py``
renders ``docs/benchmarks.md`` and the README's headline table through the same functions
from the JSON files alone, so a table in the docs is always the one a run printed.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import sys
from pathlib import Path

from perception.files import write_json as _write


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict:
    """What ran the benchmark: CPU model, cores, torch's threads (if loaded), and when."""
    torch = sys.modules.get("torch")
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads() if torch is not None else None,
        "platform": platform.platform(),
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }


def write_json(path: Path, result: dict) -> dict:
    """Write ``result`` with the machine to ``path`` atomically; returns what was written."""
    result = {**result, "machine": machine()}
    _write(path, result)
    print(f"wrote {path}")
    return result
