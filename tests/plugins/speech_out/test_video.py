"""The episode MP4: a frame per block held for the block, the dialogue as an AAC track."""

import av
import numpy as np
import pytest

from sa_moe.plugins.speech_out.video import FPS, write_episode_mp4


def test_frames_and_dialogue_round_trip(tmp_path) -> None:
    frames = [np.full((63, 64, 3), 40 * i, np.uint8) for i in range(4)]  # odd height: padded
    t = np.arange(int(16000 * 1.92)) / 16000
    wave = np.stack([0.5 * np.sin(2 * np.pi * 440 * t), 0.3 * np.sin(2 * np.pi * 220 * t)])
    path = write_episode_mp4(tmp_path / "e.mp4", frames, 0.48, wave.astype(np.float32), 16000)
    with av.open(str(path)) as c:
        v, a = c.streams.video[0], c.streams.audio[0]
        assert (v.width, v.height) == (64, 64) and a.rate == 16000 and a.channels == 2
        assert float(v.duration * v.time_base) == pytest.approx(1.92)
        images = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(images) == 4 * round(FPS * 0.48)
    means = [img.mean() for img in images[:: round(FPS * 0.48)]]
    assert means == pytest.approx([0, 40, 80, 120], abs=2)  # each block's frame, in order
    with av.open(str(path)) as c:
        got = np.concatenate([f.to_ndarray() for f in c.decode(audio=0)], axis=1)
    n = wave.shape[1]
    assert got.shape[1] >= n
    for ch in (0, 1):
        assert np.corrcoef(got[ch, :n], wave[ch])[0, 1] > 0.995  # AAC: lossy, time-aligned


def test_no_frames_is_an_error(tmp_path) -> None:
    with pytest.raises(ValueError, match="no frames"):
        write_episode_mp4(tmp_path / "e.mp4", [], 1.0)
    assert not list(tmp_path.iterdir())
