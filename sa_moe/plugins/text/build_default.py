"""Regenerate the shipped default text tokenizer: ``python -m sa_moe.plugins.text.build_default``."""

from __future__ import annotations

import argparse

from sa_moe.plugins.text.tokenizer import default_tokenizer_dir, train_default_text_tokenizer


def main(argv: list[str] | None = None) -> None:
    """Train on the shipped corpus and write ``sa_moe/data/tokenizer`` (or ``--out``)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default=str(default_tokenizer_dir()), help="output directory")
    args = parser.parse_args(argv)
    tok = train_default_text_tokenizer(args.out)
    print(f"wrote {args.out} (vocab {tok.vocab_size})")


if __name__ == "__main__":
    main()
