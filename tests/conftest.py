"""Shared fixtures: generated synthetic clips (cached on disk between runs) and the shared data folder."""

from __future__ import annotations

import fcntl
from pathlib import Path

import pytest

from mcfx.synth import SceneConfig, SynthClip, generate_clip

CACHE_DIR = Path(__file__).resolve().parent / ".cache"

SYNTH_CONFIG = SceneConfig(n_frames=60, width=512, height=288, seed=0, n_people=2, static_people=0)
SMALL_SYNTH_CONFIG = SceneConfig(n_frames=24, width=256, height=144, seed=0, n_people=2, static_people=0)


def cached_clip(config: SceneConfig) -> SynthClip:
    """Generate a clip once and keep it under tests/.cache/ as synth-<config>-<generator source>.npz (see
    SceneConfig.key), deleting versions made by older generator code. A file lock makes parallel test
    workers wait for one generation."""
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    prefix = f"synth-{config.key(include_source=False)}"
    path = CACHE_DIR / f"{prefix}-{config.key()}.npz"
    with open(CACHE_DIR / f"{prefix}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            try:
                return SynthClip.load(path)
            except Exception:  # a truncated or unreadable file: regenerate it
                path.unlink(missing_ok=True)
        clip = generate_clip(config)
        clip.save(path)
        for old in CACHE_DIR.glob(f"{prefix}-*.npz"):
            if old != path:
                old.unlink(missing_ok=True)
        return clip


@pytest.fixture(scope="session")
def synth_clip() -> SynthClip:
    """60 frames, 512x288, two walking people, hand-held camera, seed 0."""
    return cached_clip(SYNTH_CONFIG)


@pytest.fixture(scope="session")
def small_synth_clip() -> SynthClip:
    """24 frames, 256x144, two walking people, hand-held camera, seed 0 (for quick tests)."""
    return cached_clip(SMALL_SYNTH_CONFIG)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The project's shared data folder (the repository's sibling ../shared); skips when absent."""
    path = Path(__file__).resolve().parents[2] / "shared"
    if not path.is_dir():
        pytest.skip(f"shared data folder not found at {path}")
    return path


def solved_workspace_path() -> Path:
    """A real `mcfx depth` workspace of the small generated clip (camera solve with sparse points, people,
    parallax, geometric depth), kept under tests/.cache/ and shared by test workers under a file lock.
    `run_depth` runs every time: it reuses the stages whose parameters are unchanged (about a second) and
    recomputes the rest, so the workspace always matches the current pipeline's options."""
    from mcfx.pipeline import DepthOptions, run_depth
    from mcfx.progress import Progress

    clip = cached_clip(SMALL_SYNTH_CONFIG)
    folder = CACHE_DIR / f"workspace-{SMALL_SYNTH_CONFIG.key()}"
    folder.mkdir(parents=True, exist_ok=True)
    with open(CACHE_DIR / "workspace.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        video = folder / "clip.mp4"
        if not video.exists():
            clip.write_video(video)
        run_depth(video, folder / "clip.mcfx", DepthOptions(engine="geometric"), progress=Progress(quiet=True))
    return folder / "clip.mcfx"


@pytest.fixture(scope="session")
def solved_workspace() -> Path:
    """Path of the shared solved workspace (see solved_workspace_path); tests must not write into it."""
    return solved_workspace_path()
