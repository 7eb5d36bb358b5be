#!/usr/bin/env bash
# The README's three.js picture: an exported rig posed at a frame of its baked clip in three.js,
# rendered by headless Chromium (software WebGL), saved as a PNG.
#   scripts/screenshot-gltf.sh FILE.glb OUT.png [FRAME] [WIDTH HEIGHT]
#   FRAME: key index of the clip; default: the most bent frame (largest skinned displacement).
# Installs what is missing: Debian's chromium (apt-get), three (scripts/check-gltf.sh install),
# playwright-core (scripts/js/screenshot, npm, pinned). Only for making the picture: neither the
# tests nor CI (scripts/setup.sh) use Chromium.
# Made docs/images/dragonleg-three.png with
#   scripts/screenshot-gltf.sh out/dragonleg/export/rig.glb docs/images/dragonleg-three.png
# (out/dragonleg from scripts/reproduce-dragonleg.sh, i.e. `helperbones run pipeline.toml`).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
if [ $# -lt 2 ]; then sed -n '2,11p' "$0" >&2; exit 2; fi
if ! command -v chromium >/dev/null; then
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  echo "screenshot-gltf: installing chromium" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi
bash "$here/check-gltf.sh" install
shot="$here/js/screenshot"
exec 9>"$shot/.install.lock"
flock 9
if [ ! -e "$shot/node_modules/.helperbones-ok" ]; then
  echo "screenshot-gltf: installing $shot/node_modules" >&2
  (cd "$shot" && npm install --no-audit --no-fund --no-package-lock --loglevel=error) >&2
  touch "$shot/node_modules/.helperbones-ok"
fi
flock -u 9
CHROMIUM="$(command -v chromium)" node "$shot/screenshot.mjs" "$@"
