"""What a batch runs on: clip paths from files, folders, globs and list files, each with a unique name.

* a video file (or any file named directly: a bad one is reported as that clip's result);
* a folder of images (.jpg/.png, no videos): one image-sequence clip;
* any other folder: its video files and its sub-folders of images (one level, sorted by name);
* a glob (`footage/**/*.mp4`): every match, each as above;
* a list file (`.txt` / `.list`): one path or glob per line, relative to the list file; `#` comments.

Workspaces (`*.mcfx/`) and the batch's own output folder are never taken as clips.
"""

from __future__ import annotations

import glob
import re
from dataclasses import dataclass
from pathlib import Path

from mcfx.errors import McfxError
from mcfx.video import IMAGE_SUFFIXES

VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".avi", ".m4v", ".webm", ".mts", ".mxf")
LIST_SUFFIXES = (".txt", ".list")


@dataclass(frozen=True)
class ClipInput:
    name: str     # unique within the batch: the clip's folder name under the output folder
    source: Path  # absolute path of the video file or image folder


def _is_image_folder(folder: Path) -> bool:
    files = [p for p in folder.iterdir() if p.is_file()]
    return any(p.suffix.lower() in IMAGE_SUFFIXES for p in files) and not any(
        p.suffix.lower() in VIDEO_SUFFIXES for p in files)


def _from_folder(folder: Path, skip: Path | None) -> list[Path]:
    if _is_image_folder(folder):
        return [folder]
    found = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.name.endswith(".mcfx") or (skip is not None and p.resolve() == skip):
            continue
        if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
            found.append(p)
        elif p.is_dir() and _is_image_folder(p):
            found.append(p)
    return found


def _expand(item: str, base: Path, skip: Path | None, depth: int = 0) -> list[Path]:
    path = Path(item) if Path(item).is_absolute() else base / item
    if any(c in item for c in "*?["):
        matches = [Path(m) for m in sorted(glob.glob(str(path), recursive=True))]
        if not matches:
            raise McfxError(f"{item!r} matches no files", "check the pattern (quote it so the shell leaves it alone)")
        out = []
        for m in matches:
            if m.is_dir():
                out += _from_folder(m, skip)
            elif m.suffix.lower() in VIDEO_SUFFIXES:
                out.append(m)
        return out
    if not path.exists():
        raise McfxError(f"{path} does not exist", "check the path of the clip, folder or list file")
    if path.is_dir():
        return _from_folder(path, skip)
    if path.suffix.lower() in LIST_SUFFIXES:
        if depth > 4:
            raise McfxError(f"list file {path} includes itself", "remove the loop")
        out = []
        for line in path.read_text(errors="replace").splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                out += _expand(line, path.parent, skip, depth + 1)
        return out
    return [path]


def collect_clips(items: list[str] | tuple[str, ...], out_dir: str | Path | None = None,
                  known: dict[str, str] | None = None) -> list[ClipInput]:
    """Every clip the batch inputs name, once each, with unique names (`known`: source -> name from an
    earlier run of the same batch, so names never shift when clips are added)."""
    skip = Path(out_dir).resolve() if out_dir is not None else None
    sources: list[Path] = []
    seen = set()
    for item in items:
        for p in _expand(str(item), Path.cwd(), skip):
            r = p.resolve()
            if r not in seen:
                seen.add(r)
                sources.append(r)
    if not sources:
        raise McfxError(f"no clips found in {', '.join(map(str, items))}",
                        f"pass video files ({', '.join(VIDEO_SUFFIXES[:4])}, ...), image folders, globs or a list file")
    known = dict(known or {})
    taken = set(known.values())
    clips = []
    for src in sources:
        name = known.get(str(src))
        if name is None:
            stem = re.sub(r"[^A-Za-z0-9._-]+", "_", src.stem if src.is_file() else src.name).strip("._") or "clip"
            name, k = stem, 2
            while name in taken:
                name, k = f"{stem}-{k}", k + 1
            taken.add(name)
        clips.append(ClipInput(name, src))
    return clips
