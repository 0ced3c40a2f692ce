"""Place recognition against the ground truth's revisits: the bag of words (loop_closure.type=bow, the packaged
vocabulary) beside the thumbnail baseline, on synthetic loops (the camera comes back to where it started), the
synthetic desk (hand-held speed around a cluttered desk and back: source.path=desk) and the real excerpts.

A pair of keyframes is a true revisit when the ground truth puts the two cameras within 0.5 m and their viewing
directions within 30 degrees, at least mapping.loop_min_separation keyframes apart. Per recognizer: the candidates
it proposed and how many of them are true revisits (candidate precision), the loops accepted after geometric
verification and how many are true (precision), and the share of keyframes that have a true revisit for which a
loop was accepted (recall); the ATE after the graph.

    python benchmarks/place_recognition.py --write docs/benchmarks/place_recognition.md
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from _tables import Tables

import slamkit
from slamkit.core.geometry import interpolate_poses

ROOT = Path(__file__).resolve().parents[1]
SYNTH = ["source.type=synthetic", "source.path=loop", "source.width=320", "source.height=240"]
SEQUENCES: list[tuple[str, Any, list[str]]] = [
    ("synthetic loop, 1.15 turns", None, [*SYNTH, "source.n_frames=150", "source.turns=1.15", "source.translation_m=0.5"]),
    ("synthetic loop, 2 turns", None, [*SYNTH, "source.n_frames=240", "source.turns=2.0", "source.translation_m=0.6",
                                       "source.seed=5"]),
    ("synthetic desk, around and back", None, ["source.type=synthetic", "source.path=desk", "source.n_frames=424",
                                               "source.width=320", "source.height=240"]),
]


def revisits(kf: dict[int, np.ndarray], separation: int) -> set[tuple[int, int]]:
    ids = sorted(kf)
    out = set()
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            if b - a < separation:
                continue
            Ta, Tb = kf[a], kf[b]
            near = np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) < 0.5
            facing = float(Ta[:3, 2] @ Tb[:3, 2]) > np.cos(np.radians(30))
            if near and facing:
                out.add((a, b))
    return out


def score(stats: dict[str, Any], gt: list[Any]) -> dict[str, Any]:
    t_gt = np.array([p.timestamp for p in gt])
    T_gt = np.array([p.T_world_cam for p in gt])
    stamps = {int(r["new_keyframe_id"]): r["timestamp"] for r in stats["per_frame"] if "new_keyframe_id" in r}
    ids = sorted(stamps)
    poses = interpolate_poses(t_gt, T_gt, np.array([stamps[k] for k in ids]))
    kf = dict(zip(ids, poses, strict=True))
    truth = revisits(kf, stats["config_separation"])
    cands = stats["mapping"]["loop_candidates"]
    is_true = [(min(c["keyframe"], c["candidate"]), max(c["keyframe"], c["candidate"])) in truth for c in cands]
    accepted = [t for c, t in zip(cands, is_true, strict=True) if c.get("accepted")]
    with_revisit = {b for _, b in truth}
    found = {c["keyframe"] for c, t in zip(cands, is_true, strict=True) if c.get("accepted") and t}
    ate = ((stats.get("evaluation") or {}).get("ate") or {}).get("rmse_m")
    return {"keyframes": len(ids), "revisit_kfs": len(with_revisit), "proposed": len(cands), "proposed_true": sum(is_true),
            "accepted": len(accepted), "accepted_true": sum(accepted),
            "recall": len(found & with_revisit) / len(with_revisit) if with_revisit else None,
            "ate_cm": ate * 100 if ate is not None else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", type=Path, help="also write the table as a dated Markdown page")
    args = ap.parse_args()
    data = ROOT.parent / "shared" / "data"
    seqs = list(SEQUENCES) + [(p.name, p, []) for p in (data / "tum_fr1_xyz_head150", data / "tum_fr1_rpy_head150")
                              if p.exists()]
    echo = Tables("Place recognition", "Each recording with the default pipeline and `loop_closure.type` set to "
                  "each recognizer. Candidates: proposed for geometric verification (true / all); accepted: loops "
                  "that passed it (true / all); recall: keyframes with a true revisit that got an accepted loop to "
                  "one. A true revisit: cameras within 0.5 m and 30 degrees by the ground truth, at least "
                  "mapping.loop_min_separation keyframes apart.", args.write)
    echo("| recording | recognizer | keyframes | with a revisit | candidates true / all | accepted true / all "
         "| recall | ATE cm |")
    echo("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, path, overrides in seqs:
            recording = slamkit.open_recording(path, overrides=[o for o in overrides if o.startswith("source.")])
            for recognizer in ("thumbnail", "bow"):
                session = slamkit.Session.open(recording, overrides=[f"loop_closure.type={recognizer}"])
                result = session.run(Path(tmp) / f"{len(list(Path(tmp).iterdir()))}", progress=False)
                stats = dict(result.stats, config_separation=session.config.mapping.loop_min_separation)
                source = session.source()
                gt = source.ground_truth()
                source.close()
                r = score(stats, gt or [])
                recall = "-" if r["recall"] is None else f"{r['recall']:.2f}"
                ate = "-" if r["ate_cm"] is None else f"{r['ate_cm']:.2f}"
                echo(f"| {name} | {recognizer} | {r['keyframes']} | {r['revisit_kfs']} | {r['proposed_true']} / "
                     f"{r['proposed']} | {r['accepted_true']} / {r['accepted']} | {recall} | {ate} |")
    echo.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
