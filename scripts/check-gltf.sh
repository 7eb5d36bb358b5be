#!/usr/bin/env bash
# Checks exported GLB files with tools we did not write (pinned in scripts/js/package.json):
#   scripts/check-gltf.sh validate FILE...            Khronos glTF-Validator: 0 errors, 0 warnings
#   scripts/check-gltf.sh pose FILE OUT.json [FRAME...] three.js under Node: skinned vertex
#                                                      positions at key frames of the clip
#   scripts/check-gltf.sh vat DATASET OUT.json FRAME... three.js in headless Chromium plays the
#                                                      dataset's shapes.exr as a vertex animation
#                                                      texture through bind.glb's TEXCOORD_1
#   scripts/check-gltf.sh install                      only install scripts/js/node_modules (and
#                                                      scripts/js/screenshot/node_modules: playwright-core)
# Installs scripts/js/node_modules with `npm install` (exact versions, no lock file: neither
# package has dependencies of its own) when missing. Exit status 3: node or npm is not installed (scripts/setup.sh installs them).
set -euo pipefail
js="$(cd "$(dirname "$0")/js" && pwd)"
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
  echo "check-gltf: node/npm not found (Debian: apt-get install nodejs npm)" >&2
  exit 3
fi
install() {
  # Several tests may call this at once: one installs, the others wait on the lock.
  exec 9>"$js/.install.lock"
  flock 9
  if [ ! -e "$js/node_modules/.helperbones-ok" ]; then
    echo "check-gltf: installing $js/node_modules" >&2
    (cd "$js" && npm install --no-audit --no-fund --no-package-lock --loglevel=error) >&2
    touch "$js/node_modules/.helperbones-ok"
  fi
  # playwright-core (pinned in scripts/js/screenshot): drives Debian's chromium headless in the
  # browser tests (tests/web.rs, tests/vat.rs) and the README screenshots.
  if [ ! -e "$js/screenshot/node_modules/.helperbones-ok" ]; then
    echo "check-gltf: installing $js/screenshot/node_modules" >&2
    (cd "$js/screenshot" && npm install --no-audit --no-fund --no-package-lock --loglevel=error) >&2
    touch "$js/screenshot/node_modules/.helperbones-ok"
  fi
  flock -u 9
}
cmd="${1:-}"
shift || true
case "$cmd" in
  install) install ;;
  validate) install; node "$js/validate.mjs" "$@" ;;
  pose) install; node "$js/pose-three.mjs" "$@" ;;
  vat)
    if ! command -v chromium >/dev/null; then
      echo "check-gltf: chromium not found (Debian: apt-get install chromium)" >&2
      exit 3
    fi
    install; CHROMIUM="$(command -v chromium)" node "$js/screenshot/vat-three.mjs" "$@" ;;
  *) sed -n '2,11p' "$0" >&2; exit 2 ;;
esac
