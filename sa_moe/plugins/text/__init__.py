"""Text modality: local Hugging Face tokenizers and the embedded byte-level BPE default."""

from sa_moe.plugins.text.corpus import corpus_texts, read_lines, read_table
from sa_moe.plugins.text.tokenizer import (
    LAYOUT_TOKENS,
    TextTokenizer,
    TextTokenizerError,
    default_tokenizer_dir,
    train_default_text_tokenizer,
)

__all__ = [
    "LAYOUT_TOKENS",
    "TextTokenizer",
    "TextTokenizerError",
    "corpus_texts",
    "default_tokenizer_dir",
    "read_lines",
    "read_table",
    "train_default_text_tokenizer",
]
