"""`mafs extract` decode throughput vs FFmpeg on a 60 s 3840x2160 H.264 clip.

    python benchmarks/extract_throughput.py [--seconds 60]

The clip (FFmpeg's testsrc2 pattern, libx264) and a matching SRT are generated first.
Both decoders run in this command: `ffmpeg -i clip -f null -` (Debian's ffmpeg) and
`mafs extract clip --every-s 1` (a subprocess, so its peak memory is measured). Target
(issue 5): >= 0.8 of FFmpeg's decoded frames per second, peak memory < 1 GB.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import subprocess
import sys
import time

from _common import REPO, report, work_dir


def main() -> None:
    import numpy as np

    from mafs_tools.telemetry.srt import write_srt
    from mafs_tools.video import probe

    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=int, default=60)
    args = parser.parse_args()
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        sys.exit("this benchmark needs ffmpeg (apt-get install ffmpeg)")
    work = work_dir() / "extract"
    work.mkdir(exist_ok=True)
    clip = work / f"clip{args.seconds}.mp4"
    if not clip.is_file():
        subprocess.run(
            [ffmpeg, "-y", "-loglevel", "error", "-f", "lavfi",
             "-i", f"testsrc2=size=3840x2160:rate=30:duration={args.seconds}",
             "-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p", str(clip)],
            check=True,
        )  # fmt: skip
    t = np.arange(0, args.seconds + 0.01, 0.1)
    write_srt(
        clip.with_suffix(".srt"), t, 60.17 + t * 1e-5, 24.94 + t * 1e-5, np.full_like(t, 120.0)
    )
    frames = probe(clip).frames or args.seconds * 30

    start = time.perf_counter()
    subprocess.run([ffmpeg, "-loglevel", "error", "-i", str(clip), "-f", "null", "-"], check=True)
    ffmpeg_s = time.perf_counter() - start

    out = work / "route"
    shutil.rmtree(out, ignore_errors=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    start = time.perf_counter()
    subprocess.run(
        [
            str(REPO / ".venv" / "bin" / "mafs"),
            "extract",
            str(clip),
            "--out",
            str(out),
            "--every-s",
            "1",
            "--quiet",
        ],
        check=True,
    )
    mafs_s = time.perf_counter() - start
    peak_mb = max(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, before) / 1024
    report(
        "extract_throughput",
        {
            "clip": f"{args.seconds} s, 3840x2160, 30 fps, H.264 ({frames} frames)",
            "ffmpeg_decode_fps": round(frames / ffmpeg_s, 1),
            "mafs_extract_fps": round(frames / mafs_s, 1),
            "ratio_to_ffmpeg": round(ffmpeg_s / mafs_s, 3),
            "frames_written": len(list((out / "route").glob("*.jpg"))),
            "peak_memory_mb": round(peak_mb, 0),
            "targets": {"ratio_to_ffmpeg": 0.8, "peak_memory_mb": 1024},
        },
    )


if __name__ == "__main__":
    main()
