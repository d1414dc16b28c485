"""The shipped spoken-QA corpus (sa_moe/assets/corpus/qa.tsv) and its answer check."""

import re
from collections import Counter

import pytest

from sa_moe.assets import regenerate
from sa_moe.plugins.text.corpus import corpus_texts, read_lines, read_table
from sa_moe.runtime.behaviour import CANCEL_PHRASE
from sa_moe.tasks import qa_corpus as qa
from sa_moe.tasks.qa_corpus import QACorpusError, contains_answer, normalize_text, qa_pairs
from sa_moe.tasks.splits import SplitError

SPLITS = ("train", "validation", "test")


@pytest.fixture(scope="module")
def pairs() -> list[qa.QAPair]:
    return qa_pairs()


def test_at_least_2000_unique_questions_with_stable_ids(pairs):
    assert len(pairs) >= 2000
    assert len({normalize_text(p.question) for p in pairs}) == len(pairs)
    assert len({p.id for p in pairs}) == len(pairs)
    for p in pairs:
        assert re.fullmatch(rf"{qa.KIND_PREFIX[p.kind]}-\d{{4}}", p.id), p
        assert p.split in SPLITS
        assert len(p.answer.split()) <= qa.MAX_ANSWER_WORDS, p


def test_splits_are_disjoint_by_question_and_follow_the_rule(pairs):
    by_norm: dict[str, set[str]] = {}
    by_key: dict[str, set[str]] = {}
    for p in pairs:
        assert p.split == qa.split_of(p.question), p
        by_norm.setdefault(normalize_text(p.question), set()).add(p.split)
        by_key.setdefault(qa.question_key(p.question), set()).add(p.split)
    assert all(len(s) == 1 for s in by_norm.values())
    assert all(len(s) == 1 for s in by_key.values())
    # near-duplicates share a key: digits vs words, operand order, direction of a comparison
    key = qa.question_key
    assert (
        key("What is 7 plus 5?")
        == key("What is five plus seven?")
        == key("what is seven plus five")
    )
    assert (
        key("Is nine more than four?")
        == key("Is four less than nine?")
        == key("Which is bigger, four or nine?")
    )
    assert key("Which is bigger, an elephant or a mouse?") == key(
        "Which is smaller, a mouse or an elephant?"
    )
    assert key("How many days are there in a week?") == key("How many days are in a week?")
    assert key("What is twenty four minus one?") == key("What is 24 minus 1?")
    assert key("What day comes after Monday?") != key("What day comes before Monday?")


def test_every_kind_in_every_split_and_enough_test_questions(pairs):
    counts = Counter((p.kind, p.split) for p in pairs)
    assert {p.kind for p in pairs} == set(qa.KINDS)
    assert all(counts[k, s] > 0 for k in qa.KINDS for s in SPLITS), counts
    per_split = Counter(p.split for p in pairs)
    assert per_split["test"] >= 150 and per_split["validation"] >= 150
    assert 0.75 < per_split["train"] / len(pairs) < 0.85


def test_regeneration_is_byte_identical(tmp_path, pairs):
    shipped = qa.shipped_path().read_bytes()
    assert qa.render_tsv(qa.generate()).encode("utf-8") == shipped
    qa.main(["--out", str(tmp_path / "qa.tsv")])
    assert (tmp_path / "qa.tsv").read_bytes() == shipped
    regenerate.main(["--what", "qa", "--out", str(tmp_path / "assets")])
    assert (tmp_path / "assets" / "corpus" / "qa.tsv").read_bytes() == shipped
    assert qa.generate() == pairs  # the reader gives back what the generator wrote
    assert shipped.decode().splitlines()[0].split("\t") == list(qa.COLUMNS)
    assert all(line.count("\t") == 5 for line in shipped.decode().splitlines())


def test_every_answer_holds_an_accepted_form_the_question_does_not(pairs):
    for p in pairs:
        assert p.accepted and all(normalize_text(f) for f in p.accepted), p
        assert contains_answer(p.answer, p.accepted), p
        assert not contains_answer(p.question, p.accepted), p


def test_contains_answer_normalises_and_matches_whole_words():
    # case, punctuation and articles
    assert contains_answer("The answer is TWELVE!", ["twelve", "12"])
    assert contains_answer("The elephant is bigger than the mouse.", ["an elephant is bigger"])
    assert contains_answer("The capital is Washington, D.C.", ["washington d c"])
    assert contains_answer("Sorry, I can't do that.", ["I can't"])
    assert contains_answer("sorry i cant", ["I can't"])
    assert contains_answer("It is twenty-four.", ["twenty four"])
    assert contains_answer("About 384,000 kilometres.", ["384000"])
    # word boundaries: 12 is not 120, two is not twenty two's "twenty", four is not fourteen
    assert contains_answer("It is 12.", ["12"]) and not contains_answer("It is 120.", ["12"])
    assert not contains_answer("It is 112 now", ["12"])
    assert not contains_answer("Fourteen comes next.", ["four"])
    assert not contains_answer("Twelfth.", ["twelve"])
    # digit and word forms only where listed
    assert contains_answer("Seven plus five is 12.", ["twelve", "12"])
    assert not contains_answer("Seven plus five is 12.", ["twelve"])
    # a form that normalises to nothing never matches; a bare string is refused
    assert not contains_answer("The end.", ["the", ""])
    assert contains_answer("It is A, as in apple.", ["A as in apple"])
    with pytest.raises(QACorpusError, match="sequence of forms"):
        contains_answer("twelve", "twelve")


_UNITS = "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen"
_UNITS += " fifteen sixteen seventeen eighteen nineteen"
_TENS = "twenty thirty forty fifty sixty seventy eighty ninety"
_WORD = {w: i for i, w in enumerate(_UNITS.split())}
_WORD |= {w: 10 * (i + 2) for i, w in enumerate(_TENS.split())}


def _value(words: str) -> int:
    n = 0
    for w in words.lower().split():
        n = n * 100 if w == "hundred" else n + _WORD[w]
    return n


def test_arithmetic_answers_are_correct(pairs):
    ops = {"plus": lambda a, b: a + b, "minus": lambda a, b: a - b, "times": lambda a, b: a * b}
    num = r"([a-z]+(?: [a-z]+)?)"
    checked = 0
    for p in pairs:
        if p.kind != "arithmetic":
            continue
        if m := re.fullmatch(rf"What is {num} (plus|minus|times) {num}\?", p.question):
            want = ops[m[2]](_value(m[1]), _value(m[3]))
        elif m := re.fullmatch(rf"What is double {num}\?", p.question):
            want = 2 * _value(m[1])
        elif m := re.fullmatch(rf"What is half of {num}\?", p.question):
            want = _value(m[1]) / 2
        elif m := re.fullmatch(rf"What is the square root of {num}\?", p.question):
            want = _value(m[1]) ** 0.5
        else:
            continue
        got = re.fullmatch(rf".* is {num}\.", p.answer)
        assert got and _value(got[1]) == want, p
        assert str(int(want)) in p.accepted, p
        checked += 1
    assert checked >= 400


def test_qa_pairs_reads_one_split_and_names_the_valid_ones(pairs):
    test = qa_pairs("test")
    assert test == [p for p in pairs if p.split == "test"]
    assert all(isinstance(p.accepted, tuple) for p in test)
    with pytest.raises(SplitError, match="train, validation, test"):
        qa_pairs("dev")


def test_refusals_cover_every_defective_rejection_and_no_answer(pairs):
    forms = qa.refusal_forms()
    assert forms == tuple(read_lines("refusals")) and "sorry" in forms and "there is no" in forms
    for row in read_table("defective"):
        assert contains_answer(row["rejection"], forms), row
    from sa_moe.tasks.manipulation import REFUSAL

    assert contains_answer(REFUSAL.format("there is no purple bowl"), forms)
    # QA answers never read as a refusal or as the barge-in cancel phrase
    assert "Action Cancelled" in read_lines("barge_in")
    assert normalize_text("Action Cancelled") == CANCEL_PHRASE
    assert not contains_answer("Action Cancelled.", forms)
    for p in pairs:
        assert not contains_answer(p.answer, forms), p
        assert not contains_answer(p.answer, [CANCEL_PHRASE]), p


def test_corpus_texts_learn_questions_answers_and_accepted_forms_only(pairs):
    texts = set(corpus_texts())
    p = next(p for p in pairs if p.id == "arith-0001")
    assert {p.question, p.answer, *p.accepted} <= texts
    assert not {"arith-0001", "arithmetic", "train", "validation", "test"} & texts
    assert not any(" | " in t for t in texts)
