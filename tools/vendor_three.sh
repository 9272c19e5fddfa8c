#!/usr/bin/env bash
# Regenerate adapt/static/viewer/vendor/ from the npm registry's `three` package (no CDN at
# run time: the viewer serves these files itself). Version pinned in package.json.
#   usage: tools/vendor_three.sh            (runs `npm install` if node_modules/three is missing)
set -euo pipefail
cd "$(dirname "$0")/.."
[ -d node_modules/three ] || npm install --no-audit --no-fund
src=node_modules/three
dst=adapt/static/viewer/vendor
rm -rf "$dst"
mkdir -p "$dst/addons/loaders" "$dst/addons/controls" "$dst/addons/utils"
cp "$src/build/three.module.min.js" "$dst/three.module.min.js"
cp "$src/examples/jsm/loaders/GLTFLoader.js" "$dst/addons/loaders/"
cp "$src/examples/jsm/controls/OrbitControls.js" "$dst/addons/controls/"
# GLTFLoader imports ../utils/BufferGeometryUtils.js
cp "$src/examples/jsm/utils/BufferGeometryUtils.js" "$dst/addons/utils/"
cp "$src/LICENSE" "$dst/LICENSE"
node -e "console.log(require('./$src/package.json').version)" > "$dst/VERSION"
echo "vendored three $(cat "$dst/VERSION") into $dst"
