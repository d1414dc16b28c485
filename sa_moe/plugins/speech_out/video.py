"""An episode as one MP4: the front camera (one frame per block) with the dialogue as its audio
track (user left, model right), so a person sees the robot act and hears it answer in one file.

``write_episode_mp4(path, frames, block_seconds, dialogue, rate)``: H.264 video (``yuv420p``,
each block's frame held for the block at ``FPS``), AAC audio at the dialogue's rate, through
PyAV (the ``av`` dependency that also writes the datasets' videos).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import numpy as np

#: frames per second of the MP4 (a block's frame is repeated; players dislike 1 fps streams)
FPS = 10
#: samples per AAC frame
AAC_FRAME = 1024


def _even(img: np.ndarray) -> np.ndarray:
    """``img`` [H, W, 3] padded by edge pixels to even sides (yuv420p needs them)."""
    h, w = img.shape[:2]
    return np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def write_episode_mp4(
    path: str | Path,
    frames: Sequence[np.ndarray],
    block_seconds: float,
    dialogue: np.ndarray | None = None,
    rate: int = 16_000,
) -> Path:
    """Write ``frames`` (uint8 ``[H, W, 3]``, one per block) and ``dialogue`` (float ``[n]`` or
    ``[channels, n]`` in [-1, 1] at ``rate``) as an MP4 at ``path`` (atomic); returns the path.
    The video lasts ``len(frames) * block_seconds``; the audio as long as it is."""
    import av

    if not len(frames):
        raise ValueError(f"{path}: no frames to write; an episode without a camera has no video")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    per_block = max(1, round(FPS * float(block_seconds)))
    fps = Fraction(per_block) / Fraction(block_seconds).limit_denominator(1000)
    first = _even(np.asarray(frames[0], dtype=np.uint8))
    try:
        with av.open(str(tmp), "w", format="mp4") as out:
            video = out.add_stream("libx264", rate=fps)
            video.height, video.width = first.shape[:2]
            video.pix_fmt = "yuv420p"
            video.options = {"crf": "23", "preset": "veryfast"}
            audio = None
            pcm = None
            if dialogue is not None and np.asarray(dialogue).size:
                pcm = np.asarray(dialogue, dtype=np.float32)
                pcm = pcm[None] if pcm.ndim == 1 else pcm
                pcm = np.clip(pcm, -1.0, 1.0)
                layout = "stereo" if pcm.shape[0] == 2 else "mono"
                if pcm.shape[0] not in (1, 2):
                    raise ValueError(f"{path}: dialogue has {pcm.shape[0]} channels; give 1 or 2")
                audio = out.add_stream("aac", rate=int(rate), layout=layout)
            t = 0
            for img in frames:
                arr = np.ascontiguousarray(_even(np.asarray(img, dtype=np.uint8)))
                for _ in range(per_block):
                    frame = av.VideoFrame.from_ndarray(arr, format="rgb24")
                    frame.pts = t
                    out.mux(video.encode(frame))
                    t += 1
            out.mux(video.encode())
            if audio is not None and pcm is not None:
                n = pcm.shape[1]
                for s in range(0, n, AAC_FRAME):
                    chunk = pcm[:, s : s + AAC_FRAME]
                    if chunk.shape[1] < AAC_FRAME:
                        chunk = np.pad(chunk, ((0, 0), (0, AAC_FRAME - chunk.shape[1])))
                    af = av.AudioFrame.from_ndarray(
                        np.ascontiguousarray(chunk), format="fltp", layout=audio.layout.name
                    )
                    af.sample_rate, af.pts = int(rate), s
                    out.mux(audio.encode(af))
                out.mux(audio.encode())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


__all__ = ["FPS", "write_episode_mp4"]
