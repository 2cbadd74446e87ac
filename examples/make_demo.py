"""Write the project's demo clip: a generated hand-held video of a room with walking and frozen people.

    python examples/make_demo.py [--out examples/demo.mp4] [--force]

Writes the H.264 mp4 (with a synthetic audio track, so audio pass-through can be seen) and, beside it,
``<stem>_gt.npz`` with the exact ground truth (see docs/synth.md). Idempotent: when both files exist and
were made from the same settings, nothing is done.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mcfx.progress import Progress
from mcfx.synth import SceneConfig, SynthClip, generate_clip
from mcfx.workspace import atomic_save_npz


def demo_config(args: argparse.Namespace) -> SceneConfig:
    return SceneConfig(n_frames=args.frames, width=args.width, height=args.height, seed=args.seed,
                       n_people=2, static_people=1, camera_motion="handheld", camera_travel=1.5,
                       shadows=True, noise=1.0)


def ground_truth_path(video: Path) -> Path:
    return video.with_name(video.stem + "_gt.npz")


def write_ground_truth(clip: SynthClip, path: Path) -> None:
    """Compact ground truth (no images: they are in the video). Depth is float16 (about 1/2000 relative)."""
    arrays = {
        "depth": clip.depth.astype(np.float16),
        "person_ids": clip.person_ids,
        "background_depth": clip.background_depth.astype(np.float16),
        "K": clip.K,
        "world_to_cam": clip.world_to_cam,
        "joints2d": clip.joints2d,
        "joint_visible": clip.joint_visible,
        "joints3d": clip.joints3d,
        "joint_names": np.array(clip.joint_names),
        "person_moving": clip.person_moving,
        "floor_plane": clip.floor_plane,
        "fps": np.array(clip.fps),
        "config_json": np.array(json.dumps(clip.config.to_dict(), sort_keys=True)),
    }
    atomic_save_npz(path, **arrays)


def up_to_date(video: Path, gt: Path, config: SceneConfig) -> bool:
    if not (video.exists() and gt.exists()):
        return False
    try:
        with np.load(gt, allow_pickle=False) as z:
            return json.loads(str(z["config_json"])) == config.to_dict()
    except Exception:
        return False


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "demo.mp4")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=288)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-audio", action="store_true", help="write a video without an audio track")
    ap.add_argument("--force", action="store_true", help="regenerate even when the files are up to date")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    config = demo_config(args)
    video, gt = args.out, ground_truth_path(args.out)
    progress = Progress(quiet=args.quiet)
    if not args.force and up_to_date(video, gt, config):
        progress.message(f"{video} is up to date")
        return 0
    video.parent.mkdir(parents=True, exist_ok=True)
    clip = generate_clip(config, progress=progress)
    clip.write_video(video, audio=not args.no_audio)
    write_ground_truth(clip, gt)
    progress.message(f"wrote {video} ({clip.n_frames} frames, {clip.width}x{clip.height}, {clip.fps:g} fps) and {gt}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
