import numpy as np
import pytest
import torch

from sa_moe.plugins.vision import ImageTokenizer, ImageTokenizerError, VQImageTokenizer, VQVAEConfig
from sa_moe.plugins.vision.frames import render_tabletop_frames, tabletop_env_frames
from sa_moe.plugins.vision.train_vqvae import (
    mean_image_baseline_mse,
    reconstruction_mse,
    train_vqvae,
)

SMALL = VQVAEConfig(codebook_size=128, channels=32)


@pytest.fixture(scope="module")
def frames() -> tuple[np.ndarray, np.ndarray]:
    """Scripted TabletopEnv episodes (front + wrist camera); held out: other initial states."""
    return tabletop_env_frames(400, 64, seed=0), tabletop_env_frames(64, 64, seed=25)


@pytest.fixture(scope="module")
def trained(frames):
    train, held_out = frames
    return train_vqvae(train, held_out, SMALL, steps=120, batch_size=16, seed=0)


def test_rendered_frames_are_real_scenes(frames):
    train, _ = frames
    assert train.shape == (400, 64, 64, 3) and train.dtype == np.uint8
    assert train.std() > 20  # table, objects, gripper: not a flat image
    proc = render_tabletop_frames(8, 64, seed=0)
    np.testing.assert_array_equal(render_tabletop_frames(3, 64, seed=0), proc[:3])
    assert not np.array_equal(proc[0], proc[1]) and proc.std() > 20


def test_grid_shapes_and_interface():
    tok = VQImageTokenizer.from_config(SMALL)
    assert isinstance(tok, ImageTokenizer)
    assert tok.spatial_factor == 8
    assert tok.tokens_per_image(64, 64) == 64 and tok.tokens_per_image(128, 128) == 256
    x = np.zeros((2, 128, 128, 3), dtype=np.uint8)
    ids = tok.encode(x)
    assert ids.shape == (2, 16, 16) and ids.dtype == torch.long
    assert tok.decode(ids).shape == (2, 128, 128, 3)
    with pytest.raises(ImageTokenizerError, match="multiple of the spatial factor 8"):
        tok.encode(np.zeros((1, 60, 64, 3), dtype=np.uint8))
    with pytest.raises(ImageTokenizerError, match="outside the codebook"):
        tok.decode(torch.tensor([[[128]]]))


def test_short_training_beats_the_mean_image(trained, frames):
    tok, report = trained
    train, held_out = frames
    print(report)
    assert report.baseline_mse == pytest.approx(mean_image_baseline_mse(train, held_out))
    assert report.eval_mse == pytest.approx(reconstruction_mse(tok, held_out))
    assert report.eval_mse < 0.7 * report.baseline_mse
    assert report.codebook_usage > 0.2  # EMA + dead-code restarts keep codes alive


def test_save_load_gives_identical_ids(trained, frames, tmp_path):
    tok, report = trained
    _, held_out = frames
    tok.save_pretrained(tmp_path, extra={"eval_mse": report.eval_mse})
    assert {p.name for p in tmp_path.iterdir()} == {"config.json", "model.safetensors"}
    again = VQImageTokenizer.from_pretrained(tmp_path)
    torch.testing.assert_close(again.encode(held_out[:8]), tok.encode(held_out[:8]))
    np.testing.assert_array_equal(again.reconstruct(held_out[:4]), tok.reconstruct(held_out[:4]))
    with pytest.raises(ImageTokenizerError, match="train_vqvae"):
        VQImageTokenizer.from_pretrained(tmp_path / "missing")
