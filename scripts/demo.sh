#!/usr/bin/env bash
# README command 1: set up, build the demo library in assets_in/ into out/, validate it (report in out/report/).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT="${OUT:-out}"
.venv/bin/lopoly build assets_in -o "$OUT" --config assets_in/assets.toml
.venv/bin/lopoly validate "$OUT" --report "$OUT/report"
