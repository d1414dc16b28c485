import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from sa_moe.plugins.speech.audio import SAMPLE_RATE, check_audio
from sa_moe.plugins.speech.tts import (
    EspeakError,
    EspeakLibrary,
    EspeakSynthesizer,
    Speaker,
    espeak_library,
    speaker_for_seed,
)

INSTRUCTION = "Pick up the black bowl and place it on the plate."


def test_output_is_real_16khz_speech(utterance):
    assert utterance.dtype == np.float32 and utterance.ndim == 1
    check_audio(utterance, SAMPLE_RATE)  # finite, in [-1, 1], not silent
    seconds = utterance.size / SAMPLE_RATE
    assert 1.5 < seconds < 6.0  # ten words of speech
    # energy is concentrated in the speech band (100 Hz .. 4 kHz), as for a voice
    spec = np.abs(np.fft.rfft(utterance)) ** 2
    freqs = np.fft.rfftfreq(utterance.size, 1 / SAMPLE_RATE)
    band = spec[(freqs > 100) & (freqs < 4000)].sum() / spec.sum()
    assert band > 0.8


def test_resampled_length_matches_native_render():
    lib = espeak_library()
    pcm, rate = lib.synthesize(INSTRUCTION, Speaker())
    assert rate == 22050
    audio = EspeakSynthesizer(cache=False).synthesize(INSTRUCTION, Speaker())
    assert abs(audio.size - pcm.size * 16000 / 22050) <= 1


def test_deterministic_per_seed_regardless_of_history():
    s = EspeakSynthesizer(cache=False)
    a = s.synthesize(INSTRUCTION, seed=3)
    s.synthesize("Something else entirely, said by another voice.", seed=11)
    b = s.synthesize(INSTRUCTION, seed=3)
    assert np.array_equal(a, b)
    assert s.speaker(3) == speaker_for_seed(3, s.voices, s.variants)


def test_deterministic_across_processes():
    code = (
        "import hashlib; from sa_moe.plugins.speech.tts import EspeakSynthesizer;"
        f"a = EspeakSynthesizer(cache=False).synthesize({INSTRUCTION!r}, seed=5);"
        "print(hashlib.sha256(a.tobytes()).hexdigest())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    import hashlib

    here = EspeakSynthesizer(cache=False).synthesize(INSTRUCTION, seed=5)
    assert out.stdout.strip() == hashlib.sha256(here.tobytes()).hexdigest()


def test_speakers_differ_across_seeds_and_voices():
    s = EspeakSynthesizer(cache=False)
    speakers = {speaker_for_seed(i) for i in range(40)}
    assert len({sp.voice for sp in speakers}) >= 5 and len({sp.variant for sp in speakers}) >= 15
    renders = [s.synthesize("Stop the robot now.", sp) for sp in list(speakers)[:6]]
    # different voices: different durations or, at equal length, different waveforms
    for i in range(len(renders)):
        for j in range(i + 1, len(renders)):
            a, b = renders[i], renders[j]
            assert a.size != b.size or not np.allclose(a, b, atol=1e-3)
    # a female variant sounds higher than a male one: the median pitch (autocorrelation) differs
    male = s.synthesize("Hello there.", Speaker(variant="m1", pitch=40))
    female = s.synthesize("Hello there.", Speaker(variant="f2", pitch=70))
    assert _median_f0(female) > 1.3 * _median_f0(male)


def _median_f0(x: np.ndarray, sr: int = SAMPLE_RATE) -> float:
    f0s = []
    for start in range(0, x.size - 640, 320):
        frame = x[start : start + 640]
        if np.abs(frame).max() < 0.05:
            continue
        ac = np.correlate(frame, frame, "full")[639:]
        lo, hi = sr // 400, sr // 60  # 60..400 Hz
        f0s.append(sr / (lo + int(np.argmax(ac[lo:hi]))))
    return float(np.median(f0s))


def test_disk_cache_is_keyed_by_text_and_voice(tmp_path, monkeypatch):
    s = EspeakSynthesizer(cache_dir=tmp_path)
    a = s.synthesize(INSTRUCTION, seed=1)
    key = s.cache_key(INSTRUCTION, s.speaker(1))
    assert (tmp_path / key[:2] / f"{key}.npy").is_file()
    assert key != s.cache_key(INSTRUCTION, s.speaker(2))
    assert key != s.cache_key(INSTRUCTION + " ", s.speaker(1))

    def fail(*args, **kwargs):
        raise AssertionError("rendered again instead of reading the cache")

    monkeypatch.setattr(s.library, "synthesize", fail)
    assert np.array_equal(s.synthesize(INSTRUCTION, seed=1), a)
    with pytest.raises(AssertionError, match="rendered again"):
        s.synthesize(INSTRUCTION, seed=2)  # not cached yet


def test_thread_safe(tmp_path):
    s = EspeakSynthesizer(cache=False)
    jobs = [
        (f"Put the {c} block in the drawer.", seed) for c in ("red", "blue") for seed in (0, 1, 2)
    ]
    expected = {job: s.synthesize(job[0], seed=job[1]) for job in jobs}
    results: dict = {}
    errors: list = []

    def work(job):
        try:
            results[job] = s.synthesize(job[0], seed=job[1])
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(job,)) for job in jobs * 2]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for job in jobs:
        assert np.array_equal(results[job], expected[job])


def test_clean_shutdown_in_a_subprocess():
    code = (
        "import threading; from sa_moe.plugins.speech.tts import EspeakSynthesizer, espeak_library;"
        "s = EspeakSynthesizer(cache=False);"
        "ts = [threading.Thread(target=s.synthesize, args=('hello world',), kwargs={'seed': i}) for i in range(4)];"
        "[t.start() for t in ts]; [t.join() for t in ts];"
        "print(espeak_library()._tmpdir)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert not Path(out.stdout.strip()).exists()  # private library copy removed at exit


def test_clear_errors(tmp_path):
    with pytest.raises(
        EspeakError, match=r"not found at '/nonexistent/libespeak-ng.so'.*pip install"
    ):
        EspeakLibrary(library_path="/nonexistent/libespeak-ng.so")
    junk = tmp_path / "libespeak-ng.so"
    junk.write_bytes(b"not a shared library")
    with pytest.raises(EspeakError, match="could not load libespeak-ng"):
        EspeakLibrary(library_path=str(junk))
    with pytest.raises(EspeakError, match="has no 'phontab'"):
        EspeakLibrary(data_path=str(tmp_path))
    s = EspeakSynthesizer(cache=False)
    with pytest.raises(EspeakError, match=r"voice 'xx-nowhere\+m1': no such voice"):
        s.synthesize("hello", Speaker(voice="xx-nowhere", variant="m1"))
    with pytest.raises(EspeakError, match=r"rate=20 is outside .*\[80, 450\]"):
        s.synthesize("hello", Speaker(rate=20))
    with pytest.raises(EspeakError, match="non-empty string"):
        s.synthesize("   ")
