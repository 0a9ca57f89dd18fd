"""A recording as a download: CSV per channel in one zip archive, or one MATLAB file.

The recorder service runs this in a child process at low priority (``python -m
backend.recording.download SRC FORMAT DEST``), so an export never takes the recorder's own
process away from writing: the child imports NumPy and SciPy, the recorder never does. The
result is written beside ``DEST`` and renamed into place only when complete, so a download is
either whole or absent.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path

log = logging.getLogger(__name__)
SUFFIX = {"csv": ".zip", "mat": ".mat"}


def make_download(src: str | Path, fmt: str, dest: str | Path) -> Path:
    """Write ``src`` exported as ``fmt`` (``csv``: a zip of ``<channel>.csv``; ``mat``) to ``dest``.

    ``dest`` appears only once it is complete (written to a temporary name, then renamed).
    """
    from backend.recording.export import export

    src, dest = Path(src), Path(dest)
    if fmt not in SUFFIX:
        raise ValueError(f"no download format {fmt!r}: choose one of {sorted(SUFFIX)}")
    dest.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".export-", dir=dest.parent))
    try:
        if fmt == "csv":
            folder, _ = export(src, "csv", work / "csv")
            part = work / "out.zip"
            with zipfile.ZipFile(part, "w", compression=zipfile.ZIP_DEFLATED) as zf:
                for f in sorted(folder.glob("*.csv")):
                    zf.write(f, f.name)
        else:
            part, _ = export(src, "mat", work / "out.mat")
        os.replace(part, dest)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return dest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m backend.recording.download")
    p.add_argument("src", type=Path)
    p.add_argument("format", choices=sorted(SUFFIX))
    p.add_argument("dest", type=Path)
    args = p.parse_args(argv)
    try:
        make_download(args.src, args.format, args.dest)
    except (OSError, ValueError) as exc:       # a recording the reader refuses is a ValueError
        print(f"export failed: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
