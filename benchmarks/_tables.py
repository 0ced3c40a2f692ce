"""What the benchmark scripts share: their tables printed as they come and, with ``--write FILE``, written as a
dated Markdown page (docs/benchmarks/) that names the command, the machine and the library versions."""

from __future__ import annotations

import os
import platform
import shlex
import sys
from datetime import datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

LIBRARIES = ("slamkit", "numpy", "opencv-python-headless", "small-gicp", "gtsam", "kiss-icp", "open3d-cpu")


def machine() -> str:
    """CPU model, cores and memory of this machine, and the versions of the libraries that set the figures."""
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    mem = ""
    try:
        kb = int(next(line.split()[1] for line in Path("/proc/meminfo").read_text().splitlines() if line.startswith("MemTotal")))
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, StopIteration, ValueError):
        pass
    libs = []
    for lib in LIBRARIES:
        try:
            libs.append(f"{lib} {version(lib)}")
        except PackageNotFoundError:
            pass
    return f"{cpu}, {os.cpu_count()} cores{mem}; Python {platform.python_version()}, {', '.join(libs)}"


class Tables:
    """``echo(line)`` prints a line of output; :meth:`close` writes everything echoed to ``write``, if given."""

    def __init__(self, title: str, about: str, write: Path | None) -> None:
        self.title, self.about, self.write = title, about, write
        self.lines: list[str] = []

    def __call__(self, line: str = "") -> None:
        print(line, flush=True)
        self.lines.append(line)

    def close(self) -> None:
        if self.write is None:
            return
        command = " ".join(["python", *(shlex.quote(a) for a in sys.argv)])
        head = [f"# {self.title}", "", f"Written by `{command}` on {datetime.now():%Y-%m-%d %H:%M}, on {machine()}.",
                "Do not edit by hand: rerun the command.", "", self.about, ""]
        self.write.parent.mkdir(parents=True, exist_ok=True)
        self.write.write_text("\n".join([*head, *self.lines]).rstrip() + "\n")
        print(f"wrote {self.write}")
