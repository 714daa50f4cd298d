#!/usr/bin/env bash
# Configure and build into build/ (Release). Used by demo.sh and test.sh.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
JOBS="${JOBS:-$(nproc)}"
cmake -S "$ROOT" -B "$ROOT/build" -DCMAKE_BUILD_TYPE=Release > "$ROOT/build.log" 2>&1 || { cat "$ROOT/build.log"; exit 1; }
cmake --build "$ROOT/build" -j "$JOBS" >> "$ROOT/build.log" 2>&1 || { tail -60 "$ROOT/build.log"; exit 1; }
echo "build: ok (log in build.log)"
