"""Text tokenizers: any local Hugging Face tokenizer directory, or the embedded default.

The embedded default is a byte-level BPE trained with ``tokenizers`` on the corpus shipped in
``sa_moe/assets/corpus`` and saved as a ``PreTrainedTokenizerFast`` in ``sa_moe/assets/tokenizer``, so
runtime never trains. It carries the layout's tokens (``sa_moe.sequence.tokens``) as atomic special
tokens; a layout with other names adds them through ``TextTokenizer.add_special_tokens``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

from sa_moe.errors import SaMoeError
from sa_moe.plugins.text.corpus import corpus_texts
from sa_moe.sequence.tokens import ALL_SPECIAL_TOKENS

EOS_TOKEN = "<|endoftext|>"
PAD_TOKEN = "<|pad|>"
# The time-block layout's boundary and control tokens (``<|text_end|>``, ``<|silence|>``, ...;
# the paper's ``<eot>``, ``<silence>``, ...), in the layout's order.
LAYOUT_TOKENS: tuple[str, ...] = tuple(ALL_SPECIAL_TOKENS)
# The id budget the experiments' vocab layouts are drawn for: text ids [0, 1173), then the
# layout's added tokens, image ids from 1216 (dense) / 1280 (action_alone). The corpus grew past
# it (the QA table), so the BPE is capped here rather than by running out of pairs.
DEFAULT_VOCAB_SIZE = 1173


class TextTokenizerError(SaMoeError, ValueError):
    """A missing tokenizer directory, an unknown token, or bad input."""


def default_tokenizer_dir() -> Path:
    """Where the shipped default tokenizer lives (``sa_moe/assets/tokenizer``)."""
    from sa_moe.assets import TEXT_TOKENIZER, assets_root

    return assets_root() / TEXT_TOKENIZER


class TextTokenizer:
    """A thin wrapper over a Hugging Face tokenizer with the calls the layout needs.

    ``encode(text) -> list[int]`` (no BOS/EOS added), ``decode(ids) -> str``,
    ``add_special_tokens(tokens) -> ids``, ``token_id(token)``.
    """

    def __init__(self, hf_tokenizer) -> None:
        self.hf = hf_tokenizer

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> TextTokenizer:
        """Load any local tokenizer directory with ``AutoTokenizer`` (never from a hub)."""
        from transformers import AutoTokenizer

        d = Path(directory)
        if not d.is_dir():
            raise TextTokenizerError(
                f"TextTokenizer: {d} is not a directory; pass a local tokenizer directory "
                "(save_pretrained output) or use TextTokenizer.default()"
            )
        return cls(AutoTokenizer.from_pretrained(str(d), local_files_only=True))

    @classmethod
    def default(cls) -> TextTokenizer:
        """The embedded default: byte-level BPE trained on the shipped corpus."""
        from sa_moe.assets import TEXT_TOKENIZER, asset_dir

        return cls.from_pretrained(asset_dir(TEXT_TOKENIZER, must_have="tokenizer.json"))

    @property
    def vocab_size(self) -> int:
        """Number of ids including added tokens."""
        return len(self.hf)

    @property
    def eos_token_id(self) -> int | None:
        """The end-of-text id (None if the tokenizer has none)."""
        return self.hf.eos_token_id

    @property
    def pad_token_id(self) -> int | None:
        """The padding id (None if the tokenizer has none)."""
        return self.hf.pad_token_id

    def encode(self, text: str) -> list[int]:
        """Text -> ids, special tokens written in the text kept atomic, nothing prepended."""
        if not isinstance(text, str):
            raise TextTokenizerError(f"TextTokenizer.encode: expected str, got {type(text)}")
        return list(self.hf.encode(text, add_special_tokens=False))

    def decode(self, ids: Sequence[int], *, skip_special_tokens: bool = False) -> str:
        """Ids -> text (no clean-up of spaces, so ``decode(encode(t)) == t``)."""
        bad = [int(i) for i in ids if not 0 <= int(i) < self.vocab_size]
        if bad:
            raise TextTokenizerError(
                f"TextTokenizer.decode: id {bad[0]} is outside [0, {self.vocab_size}); "
                "decode only ids of this tokenizer"
            )
        return self.hf.decode(
            list(ids), skip_special_tokens=skip_special_tokens, clean_up_tokenization_spaces=False
        )

    def add_special_tokens(self, tokens: Sequence[str]) -> list[int]:
        """Add atomic special tokens (those already present keep their ids); returns their ids."""
        tokens = list(tokens)
        if any(not isinstance(t, str) or not t for t in tokens):
            raise TextTokenizerError(
                f"TextTokenizer.add_special_tokens: tokens must be non-empty strings, got {tokens}"
            )
        new = [t for t in dict.fromkeys(tokens) if t not in self.hf.get_vocab()]
        if new:
            self.hf.add_special_tokens(
                {"extra_special_tokens": new}, replace_extra_special_tokens=False
            )
        return [self.token_id(t) for t in tokens]

    def token_id(self, token: str) -> int:
        """The id of one token (special or regular); raises if it is not a single token."""
        vocab = self.hf.get_vocab()
        if token not in vocab:
            raise TextTokenizerError(
                f"TextTokenizer: {token!r} is not a token of this tokenizer; add it with "
                "add_special_tokens([...])"
            )
        return int(vocab[token])

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write the tokenizer files (``tokenizer.json``, ``tokenizer_config.json``)."""
        self.hf.save_pretrained(str(directory))
        return Path(directory)


def train_default_text_tokenizer(
    output_dir: str | Path | None = None,
    *,
    vocab_size: int = DEFAULT_VOCAB_SIZE,
    special_tokens: Sequence[str] = LAYOUT_TOKENS,
    texts: Sequence[str] | None = None,
) -> TextTokenizer:
    """Train a byte-level BPE on the shipped corpus (or ``texts``) as a PreTrainedTokenizerFast.

    Special tokens: ``<|endoftext|>`` (eos), ``<|pad|>``, then ``special_tokens``, all atomic.

    Ids 0..K-1 are the special tokens in that order, then the 256 byte symbols, then merges.
    Writes the files to output_dir when given.
    """
    from transformers import PreTrainedTokenizerFast

    specials = list(dict.fromkeys([EOS_TOKEN, PAD_TOKEN, *special_tokens]))
    bpe = Tokenizer(models.BPE())
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    bpe.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        min_frequency=2,
        special_tokens=specials,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    bpe.train_from_iterator(list(texts) if texts is not None else corpus_texts(), trainer=trainer)
    hf = PreTrainedTokenizerFast(
        tokenizer_object=bpe,
        eos_token=EOS_TOKEN,
        pad_token=PAD_TOKEN,
        extra_special_tokens=[t for t in specials if t not in (EOS_TOKEN, PAD_TOKEN)],
        clean_up_tokenization_spaces=False,
    )
    tok = TextTokenizer(hf)
    if output_dir is not None:
        tok.save_pretrained(output_dir)
    return tok
