"""One benchmark case in a fresh Python process, so that its peak memory is its own.

Shared by the benchmarks that compare whole-grid and windowed runs (``bench_costmap_blocks.py``,
``bench_features_blocks.py``): the child prints its result as one JSON line, last.
"""

from __future__ import annotations

import json
import subprocess
from typing import Any

__all__ = ["run_child"]


def run_child(cmd: list[str]) -> dict[str, Any]:
    """Run ``cmd``, print and return the JSON object on its last line of output.

    Raises ``SystemExit`` with the command and the end of its stderr when it fails.
    """
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"case failed: {' '.join(cmd)}\n{done.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    print(json.dumps(result), flush=True)
    return result
