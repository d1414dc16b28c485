"""Bad input to the rest of the surface (the speech front end, the envs, the token cache,
``DuplexSession.step``, checkpoints) gets an ``SaMoeError`` naming the thing, the value and the
way out, before any expensive work; each case asserts the class and the message's key words."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sa_moe.errors import SaMoeError

AUDIO = (np.random.default_rng(0).standard_normal(16000) * 0.1).astype(np.float32)


@pytest.fixture(scope="module")
def session():
    from sa_moe.builders import ellsa
    from sa_moe.runtime import DuplexSession

    return DuplexSession(ellsa(), max_action_tokens=4)


# ---------------------------------------------------------------------------- speech front end
def _nan_at_5():
    x = AUDIO.copy()
    x[5] = np.nan
    return x


FRONTEND_CASES = [
    ("int16 utterance", lambda fe: fe.utterance_embeddings((AUDIO * 32767).astype(np.int16)),
     "Divide int16 audio by 32768"),
    ("NaN in an utterance", lambda fe: fe.utterance_embeddings(_nan_at_5()),
     "1 non-finite samples (first at index 5"),
    ("empty utterance", lambda fe: fe.utterance_embeddings(np.zeros(0, np.float32)),
     "is empty (0 samples)"),
    ("complex utterance", lambda fe: fe.utterance_embeddings(AUDIO.astype(np.complex64)),
     "audio has dtype complex64; pass a real float waveform"),
    ("a path instead of a waveform", lambda fe: fe.utterance_embeddings("speech.wav"),
     "audio is the path 'speech.wav', not a waveform; read it first with"),
    ("stereo block [16000, 2]", lambda fe: fe.block_embeddings(np.zeros((16000, 2), np.float32)),
     "a speech block must be [16000] or [batch, 16000]"),
    ("a 44.1 kHz second as a block", lambda fe: fe.block_embeddings(np.zeros(44100, np.float32)),
     "got shape (44100,); cut the stream with chunk_blocks"),
    ("an empty block", lambda fe: fe.block_embeddings(np.zeros(0, np.float32)),
     "got shape (0,)"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("what", "call", "words"), FRONTEND_CASES, ids=[c[0] for c in FRONTEND_CASES]
)
def test_speech_front_end_refuses_by_name(session, what, call, words):
    from sa_moe.plugins.speech.audio import AudioError

    fe = session.system.encoders["speech_frontend"]
    fe.reset(1)
    with pytest.raises(AudioError) as info:
        call(fe)
    assert words in str(info.value)
    assert fe.blocks_seen == 0  # nothing was consumed


def test_audio_files_that_cannot_be_read_are_named(tmp_path):
    import soundfile as sf

    from sa_moe.plugins.speech.audio import AudioError, check_audio, read_wav

    with pytest.raises(AudioError, match=r"is at 44100 Hz; expected 16000 Hz\. Resample it"):
        check_audio(AUDIO, 44100)
    with pytest.raises(AudioError, match="nope.wav does not exist"):
        read_wav(tmp_path / "nope.wav")
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"RIFF1234WAVEjunk")
    with pytest.raises(AudioError, match="bad.wav is not a readable audio file .*convert it"):
        read_wav(bad)
    sf.write(tmp_path / "st.wav", np.zeros((1600, 2), np.float32), 16000)
    with pytest.raises(AudioError, match="st.wav has 2 channels; expected mono"):
        read_wav(tmp_path / "st.wav")


# ---------------------------------------------------------------------------- envs
def _tabletop(**kw):
    from sa_moe.plugins.envs.tabletop import TabletopEnv

    return TabletopEnv(**{"image_size": None, **kw})


def _playtable(**kw):
    from sa_moe.plugins.envs.playtable import PlayTableEnv

    return PlayTableEnv(**kw)


def _closed(make):
    env = make()
    env.reset(seed=0)
    env.close()
    return env


def _reset(env):
    env.reset(seed=0)
    return env


ENV_CASES = [
    ("tabletop unknown suite", lambda: _tabletop(suite="kitchen"),
     "unknown suite 'kitchen'; available: spatial, object, goal, long"),
    ("tabletop task index 10", lambda: _tabletop(task=10),
     "task index 10 out of range for suite 'spatial' (0..9)"),
    ("tabletop image_size '64'", lambda: _tabletop(image_size="64"),
     "image_size must be an int >= 8 or None (state-only), got '64'"),
    ("tabletop misspelt camera", lambda: _tabletop(image_size=16, cameras=("agentview_img",)),
     "unknown camera(s) ['agentview_img']; available: agentview, robot0_eye_in_hand"),
    ("tabletop step after close()", lambda: _closed(_tabletop).step(np.zeros(7)),
     "tabletop: env is closed; create a new TabletopEnv"),
    ("tabletop action [1, 7]", lambda: _reset(_tabletop()).step(np.zeros((1, 7))),
     "action must have shape (7,)"),
    ("tabletop action a word", lambda: _reset(_tabletop()).step("left"),
     "action 'left' is not 7 numbers"),
    ("playtable unknown task", lambda: _playtable(task="fly"), "unknown task 'fly'; choose one of"),
    ("playtable image_size '64'", lambda: _playtable(image_size="64"),
     "image_size must be an int or {camera: int} (pixels), got '64'"),
    ("playtable misspelt camera", lambda: _playtable(cameras=("rgb_statik",)),
     "unknown camera(s) ['rgb_statik']"),
    ("playtable step after close()", lambda: _closed(_playtable).step(np.zeros(7)),
     "playtable: env is closed; create a new PlayTableEnv"),
    ("playtable reset after close()", lambda: _closed(_playtable).reset(seed=1),
     "playtable: env is closed"),
    ("playtable NaN action", lambda: _reset(_playtable()).step([np.nan] * 7),
     "action contains NaN or inf"),
]  # fmt: skip


@pytest.mark.parametrize(("what", "call", "words"), ENV_CASES, ids=[c[0] for c in ENV_CASES])
def test_envs_refuse_by_name(what, call, words):
    from sa_moe.plugins.envs.base import EnvError

    with pytest.raises(EnvError) as info:
        call()
    assert words in str(info.value)


def test_libero_adapter_refuses_by_name(monkeypatch):
    from sa_moe.plugins.envs.base import EnvError
    from sa_moe.plugins.envs.libero_adapter import LiberoEnv
    from tests.robustness import fake_libero

    fake_libero.install(monkeypatch)
    with pytest.raises(EnvError, match="image_size must be an int >= 8 .*no state-only mode"):
        LiberoEnv(image_size=None)
    with pytest.raises(EnvError, match=r"task 10 out of range for spatial \(0..9\)"):
        LiberoEnv(task=10, image_size=8)
    env = LiberoEnv(image_size=8)
    with pytest.raises(EnvError, match=r"call reset\(seed=...\) before step\(\)"):
        env.step(np.zeros(7))
    env.close()
    with pytest.raises(EnvError, match=r"libero: step\(\) after close\(\); create a new"):
        env.step(np.zeros(7))
    with pytest.raises(EnvError, match=r"libero: reset\(\) after close\(\)"):
        env.reset(seed=0)


# ---------------------------------------------------------------------------- token cache
@pytest.fixture(scope="module")
def built_cache(tmp_path_factory):
    from sa_moe.data.cache import TokenCache
    from tests.data.test_timeline import speech_only_episode, system

    root = tmp_path_factory.mktemp("cache") / "c"
    TokenCache.build(root, [(7, speech_only_episode("asr"))], system("ellsa"))
    return root


def _npy(root: Path) -> Path:
    return next((root / "episodes").glob("*.float32.npy"))


def _cut(path: Path, keep: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


CACHE_CASES = [
    ("a cache of another system", None, "speech_alone",
     "was built with other frozen parts than this system: segment 'action_out' is cached"),
    ("a truncated manifest", lambda r: _cut(r / "manifest.json", 0.3), "ellsa",
     "manifest.json is unreadable or truncated"),
    ("a truncated episode index", lambda r: _cut(r / "episodes" / "00000007.json", 0.3), "ellsa",
     "00000007.json is unreadable or truncated"),
    ("a truncated array file", lambda r: _cut(_npy(r), 0.5), "ellsa",
     "00000007.float32.npy of episode 7 is missing, truncated or corrupt"),
    ("an array file of zero bytes", lambda r: _cut(_npy(r), 0.0), "ellsa",
     "00000007.float32.npy of episode 7 is missing, truncated or corrupt"),
    ("a missing array file", lambda r: _npy(r).unlink(), "ellsa",
     "00000007.float32.npy of episode 7 is missing"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("what", "damage", "experiment", "words"), CACHE_CASES, ids=[c[0] for c in CACHE_CASES]
)
def test_token_cache_refuses_by_name(built_cache, tmp_path, what, damage, experiment, words):
    from sa_moe.data.cache import TokenCache, TokenCacheError
    from tests.data.test_timeline import system

    root = tmp_path / "c"
    shutil.copytree(built_cache, root)
    if damage is not None:
        damage(root)
    with pytest.raises(TokenCacheError) as info:
        TokenCache.open(root, system(experiment)).episode(7)
    assert words in str(info.value)


# ---------------------------------------------------------------------------- DuplexSession.step
def _obs(size=64, batch=False):
    keys = ("agentview_image", "robot0_eye_in_hand_image")
    shape = (1, size, size, 3) if batch else (size, size, 3)
    return {k: np.zeros(shape, np.uint8) for k in keys}


STEP_CASES = [
    ("a dict instead of a BlockInput", lambda s, B: s.step({"audio": AUDIO, "obs": _obs()}),
     "step takes a BlockInput(audio, obs), got dict"),
    ("no audio (None)", lambda s, B: s.step(B(None, _obs())),
     "audio is NoneType of dtype object; give float32 samples"),
    ("audio as text", lambda s, B: s.step(B("hello", _obs())), "audio is str of dtype <U5"),
    ("obs that is not a mapping", lambda s, B: s.step(B(AUDIO, None)),
     "BlockInput.obs must be a mapping of observation key -> array, got NoneType"),
    ("RGBA frames", lambda s, B: s.step(B(AUDIO, {k: np.zeros((64, 64, 4), np.uint8)
                                                 for k in _obs()})),
     "frames must be uint8 [B, H, W, 3], got shape (1, 64, 64, 4)"),
    ("frames that change size mid-stream",
     lambda s, B: (s.step(B(AUDIO, _obs())), s.step(B(AUDIO, _obs(32)))),
     "'agentview_image' (segment 'image_front') has shape (32, 32, 3), the stream started "
     "with (64, 64, 3)"),
    ("a stream of 0 items", lambda s, B: s.reset(0),
     "batch_size must be an int >= 1 (streams in the batch), got 0"),
]  # fmt: skip


@pytest.mark.parametrize(("what", "call", "words"), STEP_CASES, ids=[c[0] for c in STEP_CASES])
def test_session_step_refuses_by_name(session, what, call, words):
    from sa_moe.runtime import BlockInput

    session.reset(1)
    with pytest.raises(SaMoeError) as info:
        call(session, BlockInput)
    assert words in str(info.value)
    assert session.block <= 1  # the refused block was not consumed
    session.reset(1)


def test_frames_of_a_new_stream_may_have_another_size(session):
    from sa_moe.runtime import BlockInput

    with session.streaming(1):
        session.step(BlockInput(AUDIO, _obs(64)))
    with session.streaming(1):
        out = session.step(BlockInput(AUDIO, _obs(32)))
    assert out.block == 0


# ---------------------------------------------------------------------------- checkpoints
def test_a_truncated_export_file_is_named_before_anything_loads(tmp_path):
    import torch
    from safetensors.torch import save_file

    from sa_moe.checkpoints import EXPORT_FILE, EXPORT_FORMAT, CorruptCheckpointError, sha256

    f = tmp_path / "experts" / "speech" / "model.safetensors"
    f.parent.mkdir(parents=True)
    save_file({"w": torch.zeros(64, 64)}, str(f))
    doc = {"format": EXPORT_FORMAT, "files": {"experts/speech/model.safetensors": {
        "bytes": f.stat().st_size, "sha256": sha256(f)}}}  # fmt: skip
    (tmp_path / EXPORT_FILE).write_text(json.dumps(doc))
    _cut(f, 0.5)
    from sa_moe.checkpoints import open_checkpoint

    with pytest.raises(CorruptCheckpointError) as info:
        open_checkpoint(tmp_path)
    msg = str(info.value)
    assert "experts/speech/model.safetensors has" in msg and "the manifest says" in msg
    assert "truncated or corrupt: export it again" in msg


def test_a_truncated_training_checkpoint_is_named(tmp_path):
    import torch
    from safetensors.torch import save_file

    from sa_moe.checkpoints import CorruptCheckpointError, open_checkpoint, sha256
    from sa_moe.train.checkpoint import FORMAT, MANIFEST

    step = tmp_path / "checkpoints" / "4"
    step.mkdir(parents=True)
    f = step / "model.safetensors"
    save_file({"w": torch.zeros(64, 64)}, str(f))
    doc = {
        "format": FORMAT,
        "step": 4,
        "files": {"model.safetensors": {"bytes": f.stat().st_size, "sha256": sha256(f)}},
    }
    (step / MANIFEST).write_text(json.dumps(doc))
    _cut(f, 0.5)
    with pytest.raises(CorruptCheckpointError) as info:
        open_checkpoint(step)
    msg = str(info.value)
    assert "does not match its manifest.json: model.safetensors has" in msg
    assert "truncated or corrupt and is not loaded" in msg
