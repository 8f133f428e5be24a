"""What every benchmark prints about the machine it ran on (imported as ``from machine_info import …``: the
benchmarks run as ``python bench/<name>.py``, so this folder is on the path)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (``platform.processor()`` is often just the architecture on Linux)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """CPU model, logical CPUs, OS, Python and numpy versions, on one line."""
    import numpy as np

    return (
        f"{cpu_model()}, {os.cpu_count()} logical CPUs; {platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, numpy {np.__version__}"
    )
