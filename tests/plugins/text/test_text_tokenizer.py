import json

import pytest

from sa_moe.plugins.text import (
    LAYOUT_TOKENS,
    TextTokenizer,
    TextTokenizerError,
    corpus_texts,
    default_tokenizer_dir,
    read_lines,
    read_table,
    train_default_text_tokenizer,
)
from sa_moe.sequence.tokens import ACTION_START, SILENCE, TEXT_END, TEXT_START


@pytest.fixture(scope="module")
def tok() -> TextTokenizer:
    return TextTokenizer.default()


def test_corpus_has_the_paper_lists():
    barge = read_lines("barge_in")
    assert barge[:10][0] == "Stop now." and "Do not move." in barge and "Action Cancelled" in barge
    kinds = {row["kind"] for row in read_table("defective")}
    assert kinds == {"visual", "semantic", "motion", "out_of_context"}
    assert len(read_table("vqa")) == 12
    assert len(read_lines("instructions_libero")) == 40
    texts = corpus_texts()
    assert len(texts) > 300
    assert "Please answer by action or text following the speech instruction" in texts
    with pytest.raises(FileNotFoundError, match="available"):
        read_table("nope")


def test_round_trips_the_whole_corpus(tok):
    texts = corpus_texts()
    for t in texts:
        assert tok.decode(tok.encode(t)) == t
    joined = "\n".join(texts)
    ids = tok.encode(joined)
    assert tok.decode(ids) == joined
    assert len(ids) < len(joined.encode("utf-8")) / 3  # BPE compresses its own corpus
    # byte-level: text never seen still round-trips
    odd = "Ünïcödé ✓ 机器人 🤖\ttabs  and  spaces"
    assert tok.decode(tok.encode(odd)) == odd


def test_layout_tokens_are_atomic(tok):
    ids = [tok.token_id(t) for t in LAYOUT_TOKENS]
    assert ids == list(range(2, 2 + len(LAYOUT_TOKENS)))  # after <|endoftext|>, <|pad|>
    assert (tok.eos_token_id, tok.pad_token_id) == (0, 1)
    text = f"{TEXT_START}Sure, I will.{SILENCE}{TEXT_END}{ACTION_START}"
    out = tok.encode(text)
    assert out[0] == tok.token_id(TEXT_START) and out[-1] == tok.token_id(ACTION_START)
    assert out[-3:-1] == [tok.token_id(SILENCE), tok.token_id(TEXT_END)]
    assert tok.decode(out) == text
    assert tok.decode(out, skip_special_tokens=True) == "Sure, I will."
    # a broken tag is ordinary text, not the special token
    assert tok.token_id(TEXT_END) not in tok.encode(TEXT_END[:-2] + " |>")


def test_add_special_tokens_keeps_existing_ids():
    t = TextTokenizer.default()
    n = t.vocab_size
    ids = t.add_special_tokens([TEXT_END, "<|user|>", "<|user|>", "<img_pad>"])
    assert ids[0] == t.token_id(TEXT_END) == 2 + LAYOUT_TOKENS.index(TEXT_END)
    assert ids[1] == ids[2] == n and ids[3] == n + 1
    assert t.vocab_size == n + 2
    assert t.encode("a<|user|>b") == [*t.encode("a"), n, *t.encode("b")]
    with pytest.raises(TextTokenizerError, match="non-empty strings"):
        t.add_special_tokens([""])


def test_retraining_reproduces_the_shipped_files(tmp_path):
    train_default_text_tokenizer(tmp_path)
    shipped = json.loads((default_tokenizer_dir() / "tokenizer.json").read_text())
    fresh = json.loads((tmp_path / "tokenizer.json").read_text())
    assert fresh["model"]["vocab"] == shipped["model"]["vocab"]
    assert fresh["model"]["merges"] == shipped["model"]["merges"]
    assert fresh["added_tokens"] == shipped["added_tokens"]


def test_save_and_load_local_dir(tok, tmp_path):
    tok.save_pretrained(tmp_path)
    again = TextTokenizer.from_pretrained(tmp_path)
    text = f"put the bowl on the plate{TEXT_END}"
    assert again.encode(text) == tok.encode(text)


def test_errors_name_the_way_out(tok, tmp_path):
    with pytest.raises(TextTokenizerError, match="not a directory"):
        TextTokenizer.from_pretrained(tmp_path / "missing")
    with pytest.raises(TextTokenizerError, match="add_special_tokens"):
        tok.token_id("<nope>")
    with pytest.raises(TextTokenizerError, match="outside"):
        tok.decode([tok.vocab_size + 5])
