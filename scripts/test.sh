#!/usr/bin/env bash
# Sets everything up on a fresh Debian 12 machine (as root), builds, and runs
# the test suite (CTest), one test per core at a time (BOKEH_TEST_JOBS sets
# how many; every test writes only to its own temporary folder).
# BOKEH_TEST_ARGS passes extra arguments to ctest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/deps.sh
bash scripts/build.sh
cd build
ctest --output-on-failure --timeout 900 -j "${BOKEH_TEST_JOBS:-$(nproc)}" ${BOKEH_TEST_ARGS:-}
