"""Benchmark runner: ``python benchmarks/run.py [SUITE ...] [--quick]`` (same as ``fourws bench``).

Pin to one core for the figures in docs/benchmarks.md: ``taskset -c 0 python benchmarks/run.py``.
"""

import sys

from fourws.cli import main

sys.exit(main(["bench", *sys.argv[1:]]))
