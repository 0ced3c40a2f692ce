#!/usr/bin/env bash
# Regenerate every table in docs/benchmarks/ (about an hour on a 2-core machine; run it on an idle machine,
# the milliseconds depend on it). Needs the TUM excerpts in ../shared/data.
set -euo pipefail
cd "$(dirname "$0")/.."
D=../shared/data
REAL=(--recording "$D/tum_fr1_xyz_head150" --recording "$D/tum_fr1_rpy_head150")
CONFIGS=(--config default --config configs/fast.yaml --config configs/accurate.yaml)
python benchmarks/pipeline.py --write docs/benchmarks/pipeline.md
python benchmarks/pipeline.py "${CONFIGS[@]}" "${REAL[@]}" --starts 0 20 40 60 \
    --title "Four start frames" --write docs/benchmarks/starts.md
python benchmarks/pipeline.py --config default --set "" --set pipeline.rolling_shutter=false \
    --set source.camera=configs/cameras/freiburg1_published.yaml "${REAL[@]}" --starts 0 20 40 60 \
    --title "The sensor models: rolling shutter and disparity gradient" --write docs/benchmarks/sensor_models.md
python benchmarks/pipeline.py "${CONFIGS[@]}" --set source.stride=2 --set source.stride=3 --set source.stride=4 \
    --set source.stride=8 "${REAL[@]}" --title "Faster motion: every n-th frame" --write docs/benchmarks/stride.md
python benchmarks/scaling.py --frames 300 1000 5000 --write docs/benchmarks/scaling.md
python benchmarks/scaling.py --frames 150 450 --set keyframes.type=every_frame --vary mapping.hot_keyframes=10,null \
    --title "Keyframe memory: a keyframe on every frame" --write docs/benchmarks/keyframe_memory.md
python benchmarks/registration.py --write docs/benchmarks/registration.md
python benchmarks/recording.py --write docs/benchmarks/recording.md
python benchmarks/thesis_study.py --write docs/benchmarks/thesis_study.md --screenshot docs/assets/compare_report.png
python benchmarks/ray_workers.py --write docs/benchmarks/ray.md
python benchmarks/network.py --write docs/benchmarks/network.md
python benchmarks/view.py --write docs/benchmarks/view.md
python benchmarks/playback.py --write docs/benchmarks/playback.md
python docs/assets/make_view_assets.py
python benchmarks/place_recognition.py --write docs/benchmarks/place_recognition.md
python benchmarks/map_sessions.py --write docs/benchmarks/maps.md
python benchmarks/surface.py --write docs/benchmarks/surface.md
DESK=${TMPDIR:-/tmp}/slamkit_bench
python benchmarks/synthetic_desk.py "$DESK/synthetic_desk"
python benchmarks/synthetic_desk.py --sharp "$DESK/synthetic_desk_sharp"
python benchmarks/pipeline.py --config default "${REAL[@]}" --recording "$DESK/synthetic_desk" \
    --recording "$DESK/synthetic_desk_sharp" --set "" --set bundle_adjustment.type=gtsam \
    --set loop_closure.type=thumbnail --set loop_closure.type=thumbnail,bundle_adjustment.type=gtsam \
    --starts 0 20 40 60 --title "Landmarks, bundle adjustment and place recognition: four start frames" \
    --write docs/benchmarks/accuracy.md
