#!/usr/bin/env bash
# The test command: sets up what the tests need (ParaView, the glTF validator and the Python
# readers that check our files), then
# runs fmt, clippy and the whole test suite in release mode.
set -euo pipefail
cd "$(dirname "$0")/.."
# Debian packages for the export checkers: ParaView 5.11 (pvpython, its own Python 3.11 with
# Debian's numpy) run under a virtual X server (xvfb-run needs xauth). Skipped when all are
# installed; on a fresh machine about 2 to 2.5 minutes (apt-get update included, ~230 MB).
APT_PACKAGES="paraview python3-paraview python3-numpy xvfb xauth chromium"
missing=""
for p in $APT_PACKAGES; do
    status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
    [ "$status" = "install ok installed" ] || missing="$missing $p"
done
if [ -n "$missing" ]; then
    start=$SECONDS
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q --no-install-recommends $missing >/dev/null
    echo "apt-get install$missing: $((SECONDS - start)) s"
fi

# The Khronos glTF validator (npm, run with the machine's node) for tests/python/check_glb.py,
# which looks for it in $GLTF_VALIDATOR_DIR (default ~/.cache/weavemap-npm).
export GLTF_VALIDATOR_DIR="${GLTF_VALIDATOR_DIR:-$HOME/.cache/weavemap-npm}"
if [ ! -f "$GLTF_VALIDATOR_DIR/node_modules/gltf-validator/package.json" ]; then
    npm install --prefix "$GLTF_VALIDATOR_DIR" --no-audit --no-fund --silent gltf-validator@2.0.0-dev.3.10
fi

python3 -m pip install --quiet --disable-pip-version-check -r tests/requirements.txt
cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings
cargo test --release
