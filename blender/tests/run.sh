#!/usr/bin/env bash
# The headless test of the Blender add-on (blender/tests/test_addon.py) in Debian's `blender` (3.4 or newer:
# `apt-get install blender`); where there is no blender it says so and succeeds. The add-on and the test run in
# a throwaway user-scripts folder. When the nsdp Python package is installed for the Python version of
# Blender's own Python, it is copied into that folder's addons/modules (where a user puts it, README "Blender")
# so the test exercises the package as well as the `nsdp` binary.
set -euo pipefail
cd "$(dirname "$0")/../.."
if ! command -v blender >/dev/null 2>&1; then
    echo "blender test: skipped (no blender on PATH; apt-get install blender)"
    exit 0
fi
export NSDP_BIN="${NSDP_BIN:-$PWD/target/release/nsdp}"
[ -x "$NSDP_BIN" ] || cargo build --release -q
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
export BLENDER_USER_SCRIPTS="$tmp/scripts"
mkdir -p "$BLENDER_USER_SCRIPTS/addons/modules"
blender_python=$(blender -b --factory-startup --python-expr 'import sys; print("PY %d.%d" % sys.version_info[:2])' 2>/dev/null \
    | sed -n 's/^PY //p')
package=$(python3 -c 'import nsdp, os, sys; print("%d.%d" % sys.version_info[:2], os.path.dirname(nsdp.__file__))' 2>/dev/null || true)
if [ -n "$package" ] && [ "${package%% *}" = "$blender_python" ]; then
    cp -r "${package#* }" "$BLENDER_USER_SCRIPTS/addons/modules/"
else
    echo "blender test: the nsdp package is not installed for Python $blender_python; testing the binary only"
fi
blender -b --factory-startup --python-exit-code 1 --python blender/tests/test_addon.py 2>&1 | grep -v '^$'
