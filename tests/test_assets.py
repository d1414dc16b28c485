"""The shipped default tokenizers: sa_moe/assets/vqvae_tabletop64 and sa_moe/assets/fast_tabletop."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import sa_moe
from sa_moe.assets import regenerate as defaults
from sa_moe.plugins.action import FastActionTokenizer, action_chunks
from sa_moe.plugins.vision import VQImageTokenizer
from sa_moe.plugins.vision.train_vqvae import mean_image_baseline_mse, reconstruction_mse

DATA = Path(sa_moe.__file__).parent / "assets"
T, D = 10, 7
# initial states neither tokenizer was trained on: VQ trained on seeds 0..3 (evaluated on 25..);
# FAST fitted on 0..39 (evaluated on 40..49 of every task; this test uses two of those)
FRESH_VQ_SEED = 41
HELD_OUT_FAST_SEEDS = (44, 49)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def fresh_frames() -> dict[str, np.ndarray]:
    """Both cameras, first frames of every task from a new initial state: {camera: [120, 64, 64, 3]}."""
    return defaults.every_task_frames(FRESH_VQ_SEED)


@pytest.fixture(scope="module")
def held_out_trajectories() -> list[np.ndarray]:
    return defaults.tabletop_action_trajectories(HELD_OUT_FAST_SEEDS)


def test_shipped_files_are_where_the_loaders_look():
    assert defaults.default_vqvae_dir().resolve() == (DATA / "vqvae_tabletop64").resolve()
    assert defaults.default_fast_dir().resolve() == (DATA / "fast_tabletop").resolve()
    vq = DATA / "vqvae_tabletop64"
    assert {p.name for p in vq.iterdir()} >= {"config.json", "model.safetensors", "README.md"}
    assert (vq / "model.safetensors").stat().st_size <= 2 * 1024 * 1024
    fast = DATA / "fast_tabletop"
    assert {p.name for p in fast.iterdir()} >= {
        "fast_config.json",
        "tokenizer.json",
        "normalizer.json",
        "README.md",
    }


def test_default_vqvae_matches_its_folder_and_sizes():
    tok = VQImageTokenizer.default()
    ref = VQImageTokenizer.from_pretrained(DATA / "vqvae_tabletop64")
    assert tok.model.config == ref.model.config
    a, b = tok.model.state_dict(), ref.model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    cfg = tok.model.config
    assert (cfg.codebook_size, cfg.channels, cfg.code_dim, cfg.n_down) == (256, 32, 32, 3)
    assert tok.tokens_per_image(64, 64) == 64
    report = json.loads((DATA / "vqvae_tabletop64" / "config.json").read_text())["train_report"]
    assert report["image_size"] == 64 and report["eval_mse"] < report["baseline_mse"] / 5


def test_default_vqvae_reconstructs_fresh_frames_of_both_cameras(fresh_frames):
    tok = VQImageTokenizer.default()
    assert set(fresh_frames) == {"agentview", "robot0_eye_in_hand"}
    for frames in fresh_frames.values():
        assert frames.shape == (120, 64, 64, 3) and frames.std() > 20  # real, varied scenes
        ids = tok.encode(frames[:8])
        assert ids.shape == (8, 8, 8) and ids.dtype == torch.int64
        assert 0 <= int(ids.min()) and int(ids.max()) < 256
    ev = defaults.vqvae_camera_eval(tok, fresh_frames)
    # baseline: the mean image of these very frames (an oracle, stronger than the training mean)
    assert ev["agentview"]["mse"] < ev["agentview"]["mean_image_mse"] / 2, ev
    assert ev["robot0_eye_in_hand"]["mse"] < ev["robot0_eye_in_hand"]["mean_image_mse"] / 4, ev
    assert ev["both"]["mse"] < ev["both"]["mean_image_mse"] / 5, ev
    assert all(r["mse"] < 0.008 for r in ev.values()), ev
    # the pooled oracle mean matches train_vqvae's own metric on the same frames
    both = np.concatenate(list(fresh_frames.values()))
    assert ev["both"]["mse"] == pytest.approx(reconstruction_mse(tok, both))
    assert ev["both"]["mean_image_mse"] == pytest.approx(mean_image_baseline_mse(both, both))


def test_default_fast_matches_its_folder(held_out_trajectories):
    tok = FastActionTokenizer.default()
    ref = FastActionTokenizer.from_pretrained(DATA / "fast_tabletop")
    assert tok.bpe.to_str() == ref.bpe.to_str()
    keys = ("scale", "min_token", "max_token", "time_horizon", "action_dim", "clip_range")
    assert {k: getattr(tok, k) for k in keys} == {k: getattr(ref, k) for k in keys}
    assert tok.normalizer.to_dict() == ref.normalizer.to_dict()
    chunks = action_chunks(tok.normalizer.normalize(held_out_trajectories[0]), T)
    assert tok.encode_batch(chunks) == ref.encode_batch(chunks)
    assert (tok.scale, tok.time_horizon, tok.action_dim) == (10.0, T, D)
    assert 64 < tok.vocab_size <= 1024
    assert tok.normalizer.gripper_dim == 6 and tok.normalizer.binarize_gripper
    assert (tok.normalizer.q_low, tok.normalizer.q_high) == (0.01, 0.99)


def test_default_fast_round_trips_held_out_chunks_within_the_rounding_bound(
    held_out_trajectories,
):
    tok = FastActionTokenizer.default()
    norm = tok.normalizer
    raw = np.concatenate([action_chunks(t, T) for t in held_out_trajectories])
    chunks = norm.normalize(raw)
    assert len(chunks) > 400
    bound = 0.5 * np.sqrt(T) / tok.scale  # |idct(rounding error)| per dim, orthonormal DCT
    lens, worst = [], 0.0
    for c in chunks:
        ids = tok.encode(c, clip=False)  # raises if a coefficient left the fitted range
        assert all(0 <= i < tok.vocab_size for i in ids)
        dec = tok.decode(ids, strict=True)
        worst = max(worst, float(np.abs(dec - c).max()))
        lens.append(len(ids))
    assert worst <= bound
    assert np.mean(lens) < T * D / 2.5  # FAST compresses the 70 coefficients >2.5x
    # raw space: gripper comes back binarised to the sign of the command, arm within bound
    out = tok.decode_actions(tok.encode(chunks[0]))
    assert set(np.unique(out[:, 6])) <= {-1.0, 1.0}
    np.testing.assert_array_equal(out[:, 6], np.where(raw[0, :, 6] > 0, 1.0, -1.0))
    span = norm.q99[:6] - norm.q01[:6]
    clipped = np.clip(raw[0, :, :6], norm.q01[:6], norm.q99[:6])
    assert np.all(np.abs(out[:, :6] - clipped) <= 0.5 * bound * span + 1e-9)


def test_defaults_are_registered_as_tokenizer_plugins():
    from sa_moe.registry.manager import PluginManager

    pm = PluginManager(
        builtins=("sa_moe.plugins.action.plugin", "sa_moe.plugins.vision.plugin"),
        autoload_entry_points=False,
    ).load()
    assert pm.problems == []
    assert pm.lookup("tokenizers", "default_vqvae") == VQImageTokenizer.default
    assert pm.lookup("tokenizers", "default_fast") == FastActionTokenizer.default
    assert isinstance(pm.lookup("tokenizers", "default_fast")(), FastActionTokenizer)
    assert pm.entry("tokenizers", "default_vqvae").meta["modality"] == "vision"
    assert pm.entry("tokenizers", "default_fast").meta["modality"] == "action"


def test_missing_defaults_name_the_regeneration_command(monkeypatch, tmp_path):
    import sa_moe.assets as assets
    from sa_moe.plugins.text.tokenizer import TextTokenizer

    monkeypatch.setattr(assets, "assets_root", lambda: tmp_path / "none")
    for load, what in (
        (VQImageTokenizer.default, "vqvae"),
        (FastActionTokenizer.default, "fast"),
        (TextTokenizer.default, "text"),
    ):
        with pytest.raises(
            assets.AssetError, match=f"`python -m sa_moe.assets.regenerate --what {what}`"
        ):
            load()


def test_loading_an_asset_imports_no_training_script_or_simulator():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from sa_moe.plugins.action.fast import FastActionTokenizer\n"
        "from sa_moe.plugins.vision.vqvae import VQImageTokenizer\n"
        "from sa_moe.plugins.text.tokenizer import TextTokenizer\n"
        "FastActionTokenizer.default(); VQImageTokenizer.default(); TextTokenizer.default()\n"
        "bad = [m for m in sys.modules if m.startswith(('sa_moe.assets.regenerate', "
        "'sa_moe.plugins.vision.train_vqvae', 'sa_moe.plugins.envs', 'mujoco', 'pybullet'))]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_fast_regeneration_is_deterministic(tmp_path):
    """``python -m sa_moe.assets.regenerate --what fast`` reproduces the shipped folder (~35 s)."""
    defaults.main(["--what", "fast", "--out", str(tmp_path)])
    for name in ("tokenizer.json", "fast_config.json", "normalizer.json"):
        assert (tmp_path / "fast_tabletop" / name).read_bytes() == (
            DATA / "fast_tabletop" / name
        ).read_bytes(), name
