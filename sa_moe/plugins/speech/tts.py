"""Text-to-speech for data with espeak-ng (the `espeakng-loader` wheel, through ctypes).

The paper synthesises its spoken instructions and questions with CosyVoice2 and speakers sampled
from LibriHeavy. Offline, with no model weights, we use espeak-ng: many languages/accents,
voice variants (`!v`), speaking rates, pitches and pitch ranges make the "speakers"; a seed picks
one deterministically (`speaker_for_seed`). Output is mono float32 at 16 kHz (espeak renders at
22.05 kHz; `scipy.signal.resample_poly` converts), cached on disk under a hash of
(text, speaker, rates, espeak version).

libespeak-ng keeps one global C state per process, so the binding is a process-wide singleton
(`espeak_library()`) whose every render runs under one lock, and each render initialises,
renders and terminates (`espeak_Terminate`) a fresh image of the library (see `EspeakLibrary`),
so nothing is left running at exit and a render never depends on the ones before it.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import json
import os
import random
import shutil
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sa_moe.errors import SaMoeError
from sa_moe.plugins.speech.audio import SAMPLE_RATE, resample

# espeak_ng constants (speak_lib.h)
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_DONT_EXIT = 0x8000
_CHARS_UTF8 = 1
_POS_CHARACTER = 1
_PARAM = {"rate": 1, "volume": 2, "pitch": 3, "range": 4, "wordgap": 7}
_EE_NOT_FOUND = 2

ENGLISH_VOICES: tuple[str, ...] = (
    "en-us",
    "en",
    "en-gb-x-rp",
    "en-gb-scotland",
    "en-029",
    "en-us-nyc",
    "en-gb-x-gbclan",
    "en-gb-x-gbcwmd",
)
"""English accents used as speaker languages by default."""

DEFAULT_VARIANTS: tuple[str | None, ...] = (
    None, "m1", "m2", "m3", "m4", "m5", "m6", "m7", "m8", "f1", "f2", "f3", "f4", "f5",
    "klatt", "klatt2", "klatt3", "klatt4", "Alex", "Andy", "Annie", "adam", "aunty", "belinda",
    "boris", "david", "ed", "edward", "grandma", "grandpa", "iven", "john", "linda", "max",
    "michel", "paul", "quincy", "steph", "travis",
)  # fmt: skip
"""Voice variants (files of `espeak-ng-data/voices/!v`) that sound like people; None = plain voice."""


class EspeakError(SaMoeError, RuntimeError):
    """espeak-ng could not be loaded or refused a request; the message says why and what to do."""


@dataclass(frozen=True)
class Speaker:
    """One espeak-ng "speaker": voice (language/accent), variant, rate, pitch and pitch range."""

    voice: str = "en-us"
    variant: str | None = None
    rate: int = 175  # words per minute, espeak accepts 80..450
    pitch: int = 50  # 0..100
    pitch_range: int = 50  # 0..100
    word_gap: int = 0  # extra pause between words, units of 10 ms
    noise_seed: int = 0  # seeds espeak-ng's random generator (pitch jitter, noise sources)

    @property
    def espeak_name(self) -> str:
        """The name given to `espeak_SetVoiceByName` (`voice+variant`)."""
        return self.voice if self.variant is None else f"{self.voice}+{self.variant}"

    def validate(self) -> None:
        """Raise `EspeakError` on parameters outside espeak's ranges."""
        for name, value, lo, hi in (
            ("rate", self.rate, 80, 450),
            ("pitch", self.pitch, 0, 100),
            ("pitch_range", self.pitch_range, 0, 100),
            ("word_gap", self.word_gap, 0, 100),
        ):
            if not lo <= value <= hi:
                raise EspeakError(
                    f"speaker {name}={value} is outside espeak-ng's range [{lo}, {hi}]"
                )


def speaker_for_seed(
    seed: int,
    voices: Sequence[str] = ENGLISH_VOICES,
    variants: Sequence[str | None] = DEFAULT_VARIANTS,
    rate_range: tuple[int, int] = (140, 200),
    pitch_range: tuple[int, int] = (30, 70),
) -> Speaker:
    """The speaker a seed picks (deterministic: same seed, same speaker, on every machine)."""
    rng = random.Random(seed)
    return Speaker(
        voice=rng.choice(list(voices)),
        variant=rng.choice(list(variants)),
        rate=rng.randint(*rate_range),
        pitch=rng.randint(*pitch_range),
        pitch_range=rng.randint(30, 80),
        noise_seed=rng.randrange(2**31),
    )


class EspeakLibrary:
    """ctypes binding of libespeak-ng (synchronous mode), one fresh library image per render.

    libespeak-ng keeps function-level statics that neither `espeak_Terminate` nor
    `espeak_Initialize` reset (e.g. the pitch-flutter phase `Flutter_ix` in wavegen.c), so the
    same text renders a few samples differently depending on what was spoken before. To make a
    render a pure function of (text, speaker), every `synthesize` loads a private copy of the
    library, initialises it, seeds its random generator (`espeak_ng_SetRandSeed`), renders,
    calls `espeak_Terminate` and unloads it (about 5 ms). The private copy (a file in a temp
    directory) keeps other users of libespeak-ng in this process out of our state. One lock
    serialises renders: the C state is global.
    """

    def __init__(self, library_path: str | None = None, data_path: str | None = None) -> None:
        try:
            import espeakng_loader
        except ImportError as e:  # pragma: no cover - a dependency of sa-moe
            raise EspeakError(
                "the espeakng-loader package is missing; pip install 'espeakng-loader>=0.2.4'"
            ) from e
        self.library_path = library_path or espeakng_loader.get_library_path()
        self.data_path = data_path or espeakng_loader.get_data_path()
        fix = "reinstall the wheel: pip install --force-reinstall 'espeakng-loader>=0.2.4'"
        if not Path(self.library_path).is_file():
            raise EspeakError(f"libespeak-ng not found at {self.library_path!r}; {fix}")
        if not (Path(self.data_path) / "phontab").is_file():
            raise EspeakError(
                f"espeak-ng data directory {self.data_path!r} has no 'phontab'; point data_path at the "
                f"espeak-ng-data folder of the espeakng-loader wheel, or {fix}"
            )
        self._tmpdir = tempfile.mkdtemp(prefix="sa_moe_espeak_")
        self._private_path = str(Path(self._tmpdir) / "libespeak-ng-private.so")
        shutil.copy2(self.library_path, self._private_path)
        self._callback_type = ctypes.CFUNCTYPE(
            ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.c_void_p
        )
        self._callback = self._callback_type(self._on_audio)  # kept alive while C may call it
        self._chunks: list[np.ndarray] = []
        self.lock = threading.Lock()
        # a fork taken while another thread renders would copy a held lock into the child
        os.register_at_fork(after_in_child=self._after_fork)
        self.native_rate = 0
        try:
            with self.lock:
                lib = self._load()
                try:
                    self.version = (lib.espeak_Info(None) or b"").decode()
                    self.native_rate = self._initialize(lib)
                    lib.espeak_Terminate()
                finally:
                    self._unload(lib)
        except BaseException:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            raise

    def _after_fork(self) -> None:
        self.lock = threading.Lock()

    def _load(self) -> ctypes.CDLL:
        try:
            lib = ctypes.CDLL(self._private_path)
        except OSError as e:
            raise EspeakError(
                f"could not load libespeak-ng from {self.library_path!r} ({e}); reinstall the wheel "
                "with pip install --force-reinstall 'espeakng-loader>=0.2.4'"
            ) from e
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_SetSynthCallback.argtypes = [self._callback_type]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetVoiceByName.restype = ctypes.c_int
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_SetParameter.restype = ctypes.c_int
        lib.espeak_ng_SetRandSeed.argtypes = [ctypes.c_long]
        lib.espeak_Synth.argtypes = [
            ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int, ctypes.c_uint,
            ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p,
        ]  # fmt: skip
        lib.espeak_Synth.restype = ctypes.c_int
        lib.espeak_Info.argtypes = [ctypes.c_void_p]
        lib.espeak_Info.restype = ctypes.c_char_p
        lib.espeak_Terminate.restype = ctypes.c_int
        return lib

    @staticmethod
    def _unload(lib: ctypes.CDLL) -> None:
        import _ctypes

        _ctypes.dlclose(lib._handle)  # refcount 0: the next _load starts from pristine statics

    def _initialize(self, lib: ctypes.CDLL) -> int:
        rate = lib.espeak_Initialize(
            _AUDIO_OUTPUT_SYNCHRONOUS, 0, self.data_path.encode(), _INITIALIZE_DONT_EXIT
        )
        if rate <= 0:
            raise EspeakError(
                f"espeak_Initialize failed (returned {rate}) with data {self.data_path!r}; "
                "reinstall espeakng-loader"
            )
        lib.espeak_SetSynthCallback(self._callback)
        return rate

    def _on_audio(self, wav: ctypes._Pointer, n: int, events: int) -> int:
        if n > 0 and wav:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        return 0  # 0 = continue synthesis

    def synthesize(self, text: str, speaker: Speaker) -> tuple[np.ndarray, int]:
        """Render `text` with `speaker`; returns (int16 samples `[n]`, native sample rate)."""
        speaker.validate()
        data = text.encode("utf-8")
        with self.lock:
            lib = self._load()
            try:
                rate = self._initialize(lib)
                status = lib.espeak_SetVoiceByName(speaker.espeak_name.encode())
                if status != 0:
                    hint = "no such voice/variant" if status == _EE_NOT_FOUND else f"error {status}"
                    raise EspeakError(
                        f"espeak-ng voice {speaker.espeak_name!r}: {hint}; use a language of "
                        f"espeak-ng-data/lang (e.g. {ENGLISH_VOICES[:3]}) and a variant of "
                        "espeak-ng-data/voices/!v"
                    )
                for name, value in (
                    ("rate", speaker.rate),
                    ("pitch", speaker.pitch),
                    ("range", speaker.pitch_range),
                    ("wordgap", speaker.word_gap),
                    ("volume", 100),
                ):
                    lib.espeak_SetParameter(_PARAM[name], value, 0)
                lib.espeak_ng_SetRandSeed(speaker.noise_seed)
                self._chunks = []
                status = lib.espeak_Synth(
                    data, len(data) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None
                )
                chunks, self._chunks = self._chunks, []
                lib.espeak_Terminate()
            finally:
                self._unload(lib)
            if status != 0:
                raise EspeakError(
                    f"espeak_Synth failed with status {status} for text {text[:60]!r}"
                )
        audio = np.concatenate(chunks) if chunks else np.zeros(0, np.int16)
        return audio, rate

    def close(self) -> None:
        """Remove the private library copy (called at interpreter exit)."""
        with self.lock:
            shutil.rmtree(self._tmpdir, ignore_errors=True)


_LIBRARY: EspeakLibrary | None = None
_LIBRARY_LOCK = threading.Lock()


def espeak_library() -> EspeakLibrary:
    """The process-wide espeak-ng binding (created on first use; its temp copy is removed at exit)."""
    global _LIBRARY
    with _LIBRARY_LOCK:
        if _LIBRARY is None:
            _LIBRARY = EspeakLibrary()
            atexit.register(_LIBRARY.close)
        return _LIBRARY


def default_cache_dir() -> Path:
    """`$SA_MOE_CACHE_DIR/tts`, else `~/.cache/sa_moe/tts`."""
    root = os.environ.get("SA_MOE_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "sa_moe") / "tts"


class EspeakSynthesizer:
    """Text -> mono float32 speech at 16 kHz with espeak-ng; registered as voice `espeak`.

    `synthesize(text, speaker=None, seed=None)`: the speaker is given, or picked by `seed`
    (`speaker_for_seed`), or the default `Speaker()`. Results are cached on disk
    (`cache_dir`, default `default_cache_dir()`; `cache=False` disables) under a SHA-256 of
    (text, speaker, sample rate, espeak version). Safe to call from several threads.
    """

    def __init__(
        self,
        *,
        sample_rate: int = SAMPLE_RATE,
        cache: bool = True,
        cache_dir: str | Path | None = None,
        voices: Sequence[str] = ENGLISH_VOICES,
        variants: Sequence[str | None] = DEFAULT_VARIANTS,
    ) -> None:
        self.sample_rate = sample_rate
        self.cache = cache
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.voices, self.variants = tuple(voices), tuple(variants)
        self.library = espeak_library()

    def speaker(self, seed: int) -> Speaker:
        """The speaker `seed` picks from this synthesizer's voices and variants."""
        return speaker_for_seed(seed, self.voices, self.variants)

    def cache_key(self, text: str, speaker: Speaker) -> str:
        """SHA-256 hex digest naming the cached waveform of (text, speaker)."""
        blob = json.dumps(
            {
                "text": text,
                "speaker": asdict(speaker),
                "rate": self.sample_rate,
                "espeak": self.library.version,
                "v": 1,
            },
            sort_keys=True,
        )
        return hashlib.sha256(blob.encode()).hexdigest()

    def synthesize(
        self, text: str, speaker: Speaker | None = None, *, seed: int | None = None
    ) -> np.ndarray:
        """Speech for `text`: float32 `[samples]` in [-1, 1] at `self.sample_rate`."""
        if not isinstance(text, str) or not text.strip():
            raise EspeakError(f"text to synthesise must be a non-empty string, got {text!r}")
        if speaker is None:
            speaker = self.speaker(seed) if seed is not None else Speaker()
        path = None
        if self.cache:
            key = self.cache_key(text, speaker)
            path = self.cache_dir / key[:2] / f"{key}.npy"
            if path.is_file():
                return np.load(path)
        pcm, rate = self.library.synthesize(text, speaker)
        if pcm.size == 0:
            raise EspeakError(
                f"espeak-ng produced no audio for {text[:60]!r} with {speaker}; is it pronounceable?"
            )
        audio = np.clip(
            resample(pcm.astype(np.float32) / 32768.0, rate, self.sample_rate), -1.0, 1.0
        )
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npy.tmp")
            with os.fdopen(fd, "wb") as f:
                np.save(f, audio)
            os.replace(tmp, path)  # atomic: concurrent writers of one key never see a partial file
        return audio

    __call__ = synthesize
