"""Episode GIFs for the report: the front camera block by block, with what was heard and said.

Records stay small: only the first ``FRAME_EPISODES`` episodes of each task (played by the model:
the baselines render no camera) keep a *frame strip*, the front camera at the end of each block
downsampled to at most ``FRAME_SIDE`` pixels, stored in the record as one PNG of the frames side
by side (``EvalEpisode.frames``: ``{"t": [block starts], "size": [h, w], "png": base64}``).
``episode_gif`` draws each frame with the block's time, the user's words heard in it and the
model's words said in it, and whether the arm acted (pillow only).
"""

from __future__ import annotations

import base64
import io
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .records import EvalEpisode

FRAME_EPISODES = 2  # episodes per task that keep a frame strip
FRAME_SIDE = 48  # the strip's frames are at most this many pixels a side
GIF_SIDE = 192  # a GIF frame's camera picture, upscaled (nearest) for reading
CAPTION_H = 58


def frame_strip(frames: Sequence[np.ndarray], times: Sequence[float]) -> dict[str, Any] | None:
    """The record's strip of ``frames`` (uint8 ``[H, W, 3]``, one per block starting at
    ``times``), each downsampled to at most ``FRAME_SIDE`` a side; None when there are none."""
    from PIL import Image

    n = min(len(frames), len(times))
    if n == 0:
        return None
    h, w = np.asarray(frames[0]).shape[:2]
    step = max(1, int(np.ceil(max(h, w) / FRAME_SIDE)))
    small = [
        np.ascontiguousarray(np.asarray(f, dtype=np.uint8)[::step, ::step, :3]) for f in frames[:n]
    ]
    strip = np.concatenate(small, axis=1)
    buf = io.BytesIO()
    Image.fromarray(strip).save(buf, format="PNG", optimize=True)
    return {
        "t": [round(float(t), 6) for t in times[:n]],
        "size": list(small[0].shape[:2]),
        "png": base64.b64encode(buf.getvalue()).decode("ascii"),
    }


def strip_frames(strip: dict[str, Any]) -> list[np.ndarray]:
    """The frames ``[h, w, 3]`` of a record's strip."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(base64.b64decode(strip["png"]))).convert("RGB"))
    h, w = strip["size"]
    return [img[:, i * w : (i + 1) * w] for i in range(img.shape[1] // w)][: len(strip["t"])]


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.truetype("DejaVuSans.ttf", size)
    except OSError:
        return ImageFont.load_default()


def episode_gif(ep: EvalEpisode, path: Path, *, ms_per_block: int | None = None) -> bool:
    """``ep``'s GIF at ``path`` (one frame per block, real time by default); False when the
    record keeps no frames."""
    from PIL import Image, ImageDraw

    if not ep.frames:
        return False
    frames = strip_frames(ep.frames)
    if not frames:
        return False
    by_t = {round(b.t, 6): b for b in ep.blocks}
    font = _font(10)
    h, w = frames[0].shape[:2]
    scale = max(1, GIF_SIDE // max(h, w))
    images = []
    for t, f in zip(ep.frames["t"], frames):
        b = by_t.get(round(float(t), 6))
        B = ep.block_seconds
        heard = " ".join(s.text for s in ep.speech if s.start < t + B and s.end > t)
        said = b.said.strip() if b is not None else ""
        pic = Image.fromarray(f).resize((w * scale, h * scale), Image.NEAREST)
        canvas = Image.new("RGB", (max(pic.width, GIF_SIDE), pic.height + CAPTION_H), "white")
        canvas.paste(pic, (0, 0))
        d = ImageDraw.Draw(canvas)
        act = " acting" if b is not None and b.acting else ""
        act += " CANCELLED" if b is not None and b.cancelled else ""
        y = pic.height + 2
        d.text((3, y), f"{ep.name} t={t:.2f}s{act}", fill="black", font=font)
        d.text((3, y + 14), "heard: " + textwrap.shorten(heard or "-", 34), fill="navy", font=font)
        d.text(
            (3, y + 28), "said: " + textwrap.shorten(said or "-", 35), fill="darkgreen", font=font
        )
        images.append(canvas.convert("P", palette=Image.ADAPTIVE))
    duration = ms_per_block or int(round(1000 * ep.block_seconds))
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0)
    return True


def write_gifs(out: Path, episodes: Sequence[EvalEpisode]) -> list[Path]:
    """``out/plots/episode-<name>.gif`` for every record that keeps frames; returns the paths."""
    paths = []
    for ep in episodes:
        p = Path(out) / "plots" / f"episode-{ep.name}.gif"
        if episode_gif(ep, p):
            paths.append(p)
    return paths
