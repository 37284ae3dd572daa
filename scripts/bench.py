#!/usr/bin/env python
"""Benchmark suite (same as ``fara-gym bench``): python scripts/bench.py [--out DIR] [--quick]."""

import sys

from fara_app.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
