from __future__ import annotations

import hashlib
import re
from pathlib import Path

from slamkit.io.tum_folder import write_tum_folder
from slamkit.testing import resolve

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_regenerating_the_sample_gives_identical_files(tmp_path):
    script = (RECORDINGS / "generate.sh").read_text()
    args = re.findall(r"--set ([^\s)]+)", script)
    source = resolve(args).stage("source").build()
    write_tum_folder(source.frames(), tmp_path / "sample_room", source.ground_truth(),
                     depth_latency_s=source.known_depth_latency())  # (as slamkit record writes it)
    assert _digest(tmp_path / "sample_room") == _digest(RECORDINGS / "sample_room")
