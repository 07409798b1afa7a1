#!/usr/bin/env bash
# Makes docs/blender.png: the add-on's panel and the deformed fox in Blender's own window. Needs blender and
# xvfb-run (`apt-get install blender xvfb`) and the package installed for Blender's Python version (see
# run.sh). Runs test_addon.py to build and save the scene, then screenshot.py in a virtual display.
set -euo pipefail
cd "$(dirname "$0")/../.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
export BLENDER_USER_SCRIPTS="$tmp/scripts" NSDP_BIN="${NSDP_BIN:-$PWD/target/release/nsdp}"
mkdir -p "$BLENDER_USER_SCRIPTS/addons/modules"
package=$(python3 -c 'import nsdp, os; print(os.path.dirname(nsdp.__file__))')
cp -r "$package" "$BLENDER_USER_SCRIPTS/addons/modules/"
NSDP_BLENDER_SAVE="$tmp/fox.blend" blender -b --factory-startup --python-exit-code 1 \
    --python blender/tests/test_addon.py > "$tmp/test.log" 2>&1 || { cat "$tmp/test.log"; exit 1; }
NSDP_SCREENSHOT="$PWD/docs/blender.png" xvfb-run -a -s "-screen 0 1600x1100x24" \
    blender --factory-startup "$tmp/fox.blend" --python blender/tests/screenshot.py 2>&1 | grep -E "saved|Error" || true
