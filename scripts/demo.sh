#!/usr/bin/env bash
# Sets everything up on a fresh Debian 12 machine (as root), builds, and
# renders the bundled sample: out/demo.exr and its preview out/demo.png.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/deps.sh
bash scripts/build.sh
mkdir -p out
# the sample pass carries its camera and lens in its header (written by bokeh trace);
# the flags below refocus it and pick another lens
./build/bokeh render samples/passes/composition.exr -o out/demo.exr --preview out/demo.png --runstats
./build/bokeh render samples/passes/composition.exr -o out/demo_refocus.exr --preview out/demo_refocus.png \
  --focus-distance 1.25 --f-stop 2 --preset hexagon
echo "demo: wrote out/demo.exr + out/demo.png (the camera and lens in the pass's header: vintage, f/1.4, focus 2 m)"
echo "      and out/demo_refocus.exr + .png (refocused on the fence at 1.25 m, f/2, six blades)"
