#!/usr/bin/env bash
# Regenerates the sample recordings from slamkit's own synthetic scene (deterministic: same bytes each time).
# tests/test_recordings.py checks that this reproduces the committed files exactly.
set -euo pipefail
cd "$(dirname "$0")"
SAMPLE_ARGS=(--set source.type=synthetic --set source.width=320 --set source.height=240
             --set source.n_frames=20 --set source.seed=0)
rm -rf sample_room
slamkit record -q "${SAMPLE_ARGS[@]}" --out sample_room
