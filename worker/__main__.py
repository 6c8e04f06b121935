"""``python -m worker``: the same as ``demcal worker`` (used by the local pool)."""

from __future__ import annotations

import sys

from worker.cli import worker_main

if __name__ == "__main__":
    sys.exit(worker_main(sys.argv[1:]))
