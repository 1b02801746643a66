#!/usr/bin/env bash
# The test command: sets up what the tests need (the Python readers that check our files), then
# runs fmt, clippy and the whole test suite in release mode.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -r tests/requirements.txt
cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings
cargo test --release
