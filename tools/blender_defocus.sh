#!/usr/bin/env bash
# Blender's compositor Defocus node as an external method for `bokeh compare`:
#   tools/blender_defocus.sh IN.exr OUT.exr
# The camera comes from IN.exr's bokeh:* header (as written by bokeh trace).
# First use installs Blender as a Python module (pip install bpy==5.0.1, about
# 820 MB) into .venv-blender beside the checkout; a failed install exits 3
# with the reason, so the harness can report it.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-blender"
IN="$1"; OUT="$2"
if ! "$VENV/bin/python" -c "import bpy" 2>/dev/null; then
  echo "blender_defocus: installing bpy 5.0.1 into $VENV (once, ~820 MB)" >&2
  { /usr/bin/python3 -m venv "$VENV" && "$VENV/bin/python" -m pip install -q --disable-pip-version-check bpy==5.0.1; } >&2 \
    || { echo "blender_defocus: ERROR: could not install bpy (pip install bpy==5.0.1 failed)" >&2; exit 3; }
fi
attr() { oiiotool --info -v "$IN" | sed -n "s/^ *$1: \"\{0,1\}\([^\"]*\)\"\{0,1\}$/\1/p" | head -1; }
W=$(oiiotool --info "$IN" | sed -n 's/.*: *\([0-9]*\) x *\([0-9]*\).*/\1/p' | head -1)
H=$(oiiotool --info "$IN" | sed -n 's/.*: *\([0-9]*\) x *\([0-9]*\).*/\2/p' | head -1)
F=$(attr "bokeh:focal_length_mm"); N=$(attr "bokeh:f_stop"); S=$(attr "bokeh:focus_distance"); SW=$(attr "bokeh:sensor_width_mm")
if [ -z "$F" ] || [ -z "$N" ] || [ -z "$S" ]; then
  echo "blender_defocus: ERROR: $IN: no bokeh:focal_length_mm / f_stop / focus_distance in the header" >&2; exit 2
fi
TMP=$(mktemp -d); trap 'rm -rf "$TMP"' EXIT
oiiotool "$IN" --ch R,G,B,A -o "$TMP/rgba.exr"
oiiotool "$IN" --ch Z,Z,Z --chnames R,G,B -o "$TMP/z.exr"
"$VENV/bin/python" "$ROOT/tools/blender_defocus.py" "$TMP/rgba.exr" "$TMP/z.exr" "$TMP/out.exr" \
  --width "$W" --height "$H" --focal-length "$F" --f-stop "$N" --focus-distance "$S" --sensor-width "${SW:-36}" > "$TMP/log" 2>&1 \
  || { tail -20 "$TMP/log" >&2; exit 1; }
mv "$TMP/out.exr" "$OUT"
