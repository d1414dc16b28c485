"""The shipped spoken-QA corpus: a deterministic generator, its reader and the answer check.

``generate()`` builds every question/answer pair from templates and fact tables written for this
project (pure Python, no network, no randomness beyond SHA-256 of fixed strings), so
``python -m sa_moe.tasks.qa_corpus --out sa_moe/assets/corpus/qa.tsv`` rewrites the shipped file
byte for byte. Kinds (a small model can learn them; a user can check them):

- ``arithmetic``: small sums, differences, products, doubles, halves, square roots, in words;
- ``counting``: legs, wheels and other fixed counts, word problems, items in a spoken list;
- ``comparison``: which of two numbers or things is bigger (heavier, faster, ...), yes/no forms;
- ``colour_shape``: colours of things, mixing paint, the rainbow, sides and corners of shapes;
- ``sequence``: days, months, seasons, numbers, letters and planets before/after/between;
- ``units``: minutes in an hour, centimetres in a metre, and small multiples;
- ``world``: capitals, continents, animals, planets, science facts that stay true;
- ``words``: opposites and irregular plurals;
- ``chat``: questions to the robot about itself and small talk (scene-independent).

Scene questions ("What colour is the bowl?") are not in this corpus: their answers depend on the
scene, so the simulators generate them with their answers (``context_vqa``, ``vqa.tsv``).

Each row: ``id`` (``<prefix>-NNNN``, numbered in generation order within its kind), ``kind``,
``question``, ``answer`` (one short sentence, at most 16 words), ``accepted`` (answer forms for
``contains_answer``, joined by `` | ``; none of them occurs in the question, so echoing the
question never scores) and ``split``.

Split rule: a question's split is a hash of its ``question_key``: the set of its content words
after ``normalize_text`` (lower case, punctuation and articles dropped), with number words read as
digits, question words and other function words dropped, and comparatives (more, less, bigger,
heavier, ...) read as one word. So word order, digits against words and the direction of a
comparison do not matter: "What is 7 plus 5?", "What is five plus seven?", "Is nine more than
four?" / "Is four less than nine?" / "Which is bigger, four or nine?" share a split. Questions
about one fact from two sides ("What is the capital of France?" / "Paris is the capital of which
country?") are different questions and may fall in different splits.
"""

from __future__ import annotations

import argparse
import hashlib
import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sa_moe.errors import SaMoeError
from sa_moe.tasks.splits import SPLITS, check_split

COLUMNS: tuple[str, ...] = ("id", "kind", "question", "answer", "accepted", "split")
ACCEPTED_SEPARATOR = " | "
SEED = "sa-moe-qa-1"  # salts every deterministic choice of the generator
MAX_ANSWER_WORDS = 16
#: share of question keys per split (``hash(key) * 100`` below 80: train, below 90: validation)
SPLIT_PERCENT: dict[str, int] = {"train": 80, "validation": 10, "test": 10}
KIND_PREFIX: dict[str, str] = {
    "arithmetic": "arith",
    "counting": "count",
    "comparison": "compare",
    "colour_shape": "colour",
    "sequence": "seq",
    "units": "unit",
    "world": "world",
    "words": "word",
    "chat": "chat",
}
KINDS: tuple[str, ...] = tuple(KIND_PREFIX)


class QACorpusError(SaMoeError, ValueError):
    """A malformed QA row, an unknown split, or a generator rule broken."""


@dataclass(frozen=True)
class QAPair:
    """One question with its reference answer and the forms an answer is scored against."""

    id: str
    kind: str
    question: str
    answer: str
    accepted: tuple[str, ...]
    split: str


# -- normalisation and scoring ----------------------------------------------------------------
_ARTICLES = frozenset({"a", "an", "the"})
_APOSTROPHES = re.compile(r"['\u2019]")
_THOUSANDS = re.compile(r"(?<=\d),(?=\d{3}\b)")
_NON_WORD = re.compile(r"[^0-9a-z]+")


def normalize_text(text: str) -> str:
    """Lower case, apostrophes dropped ("can't" -> "cant"), ``1,000`` -> ``1000``, every other
    punctuation mark a space, the articles a/an/the dropped, spaces collapsed."""
    t = _THOUSANDS.sub("", _APOSTROPHES.sub("", text.lower()))
    return " ".join(w for w in _NON_WORD.sub(" ", t).split() if w not in _ARTICLES)


def contains_answer(answer: str, accepted: Sequence[str]) -> bool:
    """True when the normalised answer holds one normalised accepted form as whole words.

    Word-boundary containment: "twelve" and "12" match "it is 12 now", "12" does not match "120";
    a form that normalises to nothing (a bare article) never matches.
    """
    if isinstance(accepted, str):
        raise QACorpusError(
            f"contains_answer: accepted must be a sequence of forms, got the string {accepted!r}; "
            "pass [form] or split it on ' | '"
        )
    said = f" {normalize_text(answer)} "
    for form in accepted:
        f = normalize_text(form)
        if f and f" {f} " in said:
            return True
    return False


# -- split assignment -------------------------------------------------------------------------
_UNITS = (
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
    "fifteen sixteen seventeen eighteen nineteen"
).split()
_TENS = "twenty thirty forty fifty sixty seventy eighty ninety".split()
_NUMBER_VALUE = {w: i for i, w in enumerate(_UNITS)} | {
    w: 10 * (i + 2) for i, w in enumerate(_TENS)
}
_STOPWORDS = frozenset(
    "what which who is are was does do did how there in of on to and or than it its that this "
    "you your i me my when where can will would please tell comes come many much".split()
)
_COMPARATIVES = frozenset(
    "more less fewer bigger smaller larger greater heavier lighter faster slower hotter colder "
    "taller shorter longer".split()
)


def _numbers_as_digits(words: list[str]) -> list[str]:
    """``["twenty", "four", "legs"]`` -> ``["24", "legs"]`` (cardinals up to the thousands)."""
    out: list[str] = []
    total = current = 0
    in_number = False
    for i, w in enumerate(words):
        nxt = words[i + 1] if i + 1 < len(words) else ""
        if w in _NUMBER_VALUE:
            current += _NUMBER_VALUE[w]
            in_number = True
        elif in_number and w == "hundred":
            current *= 100
        elif in_number and w == "thousand":
            total, current = total + current * 1000, 0
        elif in_number and w == "and" and nxt in _NUMBER_VALUE:
            continue
        else:
            if in_number:
                out.append(str(total + current))
                total = current = 0
                in_number = False
            out.append(w)
    if in_number:
        out.append(str(total + current))
    return out


def question_key(question: str) -> str:
    """The words that decide a question's split (see the module docstring)."""
    words = _numbers_as_digits(normalize_text(question).split())
    kept = {"<cmp>" if w in _COMPARATIVES else w for w in words if w not in _STOPWORDS}
    return " ".join(sorted(kept))


def split_of(question: str) -> str:
    """``train`` / ``validation`` / ``test`` for a question, from a SHA-256 of its key."""
    h = hashlib.sha256(f"{SEED}:{question_key(question)}".encode()).digest()
    bucket = int.from_bytes(h[:8], "big") % 100
    edge = 0
    for name in SPLITS:
        edge += SPLIT_PERCENT[name]
        if bucket < edge:
            return name
    raise QACorpusError(f"SPLIT_PERCENT {SPLIT_PERCENT} does not sum to 100")


# -- words for numbers ------------------------------------------------------------------------
def number_words(n: int) -> str:
    """``24`` -> ``"twenty four"``, ``365`` -> ``"three hundred and sixty five"`` (0..999999)."""
    if not 0 <= n < 1_000_000:
        raise QACorpusError(f"number_words: {n} is outside 0..999999")
    if n < 20:
        return _UNITS[n]
    if n < 100:
        tens, unit = divmod(n, 10)
        return _TENS[tens - 2] + (f" {_UNITS[unit]}" if unit else "")
    if n < 1000:
        hundreds, rest = divmod(n, 100)
        return f"{_UNITS[hundreds]} hundred" + (f" and {number_words(rest)}" if rest else "")
    thousands, rest = divmod(n, 1000)
    head = f"{number_words(thousands)} thousand"
    if not rest:
        return head
    return f"{head} and {number_words(rest)}" if rest < 100 else f"{head} {number_words(rest)}"


_ORDINAL_UNITS = (
    "zeroth first second third fourth fifth sixth seventh eighth ninth tenth eleventh twelfth "
    "thirteenth fourteenth fifteenth sixteenth seventeenth eighteenth nineteenth"
).split()
_ORDINAL_TENS = "twentieth thirtieth".split()


def ordinal_words(n: int) -> str:
    """``3`` -> ``"third"``, ``26`` -> ``"twenty sixth"`` (1..39)."""
    if not 1 <= n < 40:
        raise QACorpusError(f"ordinal_words: {n} is outside 1..39")
    if n < 20:
        return _ORDINAL_UNITS[n]
    tens, unit = divmod(n, 10)
    return _ORDINAL_TENS[tens - 2] if not unit else f"{_TENS[tens - 2]} {_ORDINAL_UNITS[unit]}"


def number_forms(n: int) -> tuple[str, ...]:
    """The accepted forms of a number: words (with and without "and"), then digits."""
    w = number_words(n)
    forms = [w, w.replace(" and ", " ")] if " and " in w else [w]
    return (*forms, str(n))


def _cap(text: str) -> str:
    return text[:1].upper() + text[1:]


def _pick(tag: str, options: Sequence):
    """One of ``options`` chosen by a SHA-256 of ``tag`` (stable on every machine and Python)."""
    h = hashlib.sha256(f"{SEED}:{tag}".encode()).digest()
    return options[int.from_bytes(h[:8], "big") % len(options)]


def _with_article(noun: str) -> str:
    return ("an " if noun[0] in "aeiou" else "a ") + noun


# An item: (question, answer, accepted forms) before ids and splits are given.
Item = tuple[str, str, tuple[str, ...]]


def _drop_echoes(items: list[Item]) -> list[Item]:
    """Templated items whose question already holds the answer ("the square root of twenty five"
    is "five") are left out: echoing the question would score."""
    return [it for it in items if not contains_answer(it[0], it[2])]


# -- arithmetic -------------------------------------------------------------------------------
def _arithmetic() -> list[Item]:
    out: list[Item] = []
    ops = (
        ("plus", lambda a, b: a + b, [(a, b) for a in range(1, 13) for b in range(1, 13)]),
        (
            "minus",
            lambda a, b: a - b,
            [(a, b) for a in range(2, 21) for b in range(1, a) if a - b != b],
        ),
        ("times", lambda a, b: a * b, [(a, b) for a in range(2, 11) for b in range(2, 11)]),
    )
    for word, fn, pairs in ops:
        for a, b in pairs:
            c = fn(a, b)
            q = f"What is {number_words(a)} {word} {number_words(b)}?"
            ans = f"{_cap(number_words(a))} {word} {number_words(b)} is {number_words(c)}."
            out.append((q, ans, number_forms(c)))
    for a in range(2, 21):
        out.append(
            (
                f"What is double {number_words(a)}?",
                f"Double {number_words(a)} is {number_words(2 * a)}.",
                number_forms(2 * a),
            )
        )
    for a in range(4, 41, 2):
        out.append(
            (
                f"What is half of {number_words(a)}?",
                f"Half of {number_words(a)} is {number_words(a // 2)}.",
                number_forms(a // 2),
            )
        )
    for r in range(2, 11):
        out.append(
            (
                f"What is the square root of {number_words(r * r)}?",
                f"The square root of {number_words(r * r)} is {number_words(r)}.",
                number_forms(r),
            )
        )
    out.append(
        ("What is the smallest prime number?", "The smallest prime number is two.", number_forms(2))
    )
    return _drop_echoes(out)


# -- counting ---------------------------------------------------------------------------------
_LEGS = {
    "spider": 8, "scorpion": 8, "ant": 6, "bee": 6, "beetle": 6, "butterfly": 6, "ladybird": 6,
    "grasshopper": 6, "dog": 4, "cat": 4, "horse": 4, "cow": 4, "sheep": 4, "pig": 4, "goat": 4,
    "elephant": 4, "giraffe": 4, "zebra": 4, "lion": 4, "tiger": 4, "bear": 4, "mouse": 4,
    "rabbit": 4, "frog": 4, "lizard": 4, "chicken": 2, "duck": 2, "owl": 2, "eagle": 2,
    "parrot": 2, "penguin": 2, "ostrich": 2, "flamingo": 2, "person": 2,
}  # fmt: skip
_FIXED_COUNTS: tuple[tuple[str, str, int], ...] = (
    ("How many wheels does a bicycle have?", "A bicycle has {} wheels.", 2),
    ("How many wheels does a tricycle have?", "A tricycle has {} wheels.", 3),
    ("How many wheels does a car have?", "A car has {} wheels.", 4),
    ("How many wheels does a motorbike have?", "A motorbike has {} wheels.", 2),
    ("How many wheels does a unicycle have?", "A unicycle has {} wheel.", 1),
    ("How many fingers are on one hand?", "There are {} fingers on one hand.", 5),
    ("How many toes are on one foot?", "There are {} toes on one foot.", 5),
    ("How many eyes does a person have?", "A person has {} eyes.", 2),
    ("How many wings does a bird have?", "A bird has {} wings.", 2),
    ("How many wings does a bee have?", "A bee has {} wings.", 4),
    ("How many arms does an octopus have?", "An octopus has {} arms.", 8),
    ("How many hearts does an octopus have?", "An octopus has {} hearts.", 3),
    ("How many arms does a starfish usually have?", "A starfish usually has {} arms.", 5),
    ("How many strings does a standard guitar have?", "A standard guitar has {} strings.", 6),
    (
        "How many players are on a soccer team on the field?",
        "A soccer team has {} players on the field.",
        11,
    ),
    ("How many legs does a table usually have?", "A table usually has {} legs.", 4),
    ("How many sides does a coin have?", "A coin has {} sides.", 2),
    ("How many months have thirty one days?", "{} months have thirty one days.", 7),
    ("How many continents are there?", "There are {} continents.", 7),
    ("How many bones are in the adult human body?", "An adult human body has {} bones.", 206),
    ("How many keys does a piano usually have?", "A piano usually has {} keys.", 88),
    ("How many planets are in our solar system?", "There are {} planets in our solar system.", 8),
)
_NOUNS = (
    ("apple", "apples"), ("pencil", "pencils"), ("book", "books"), ("cup", "cups"),
    ("block", "blocks"), ("ball", "balls"), ("bowl", "bowls"), ("coin", "coins"),
    ("cookie", "cookies"), ("flower", "flowers"), ("shell", "shells"), ("sticker", "stickers"),
)  # fmt: skip
_NAMES = ("Tom", "Ana", "Sam", "Mia", "Leo", "Zoe")
_LISTS: dict[str, tuple[str, ...]] = {
    "animals": ("cat", "dog", "cow", "pig", "duck", "horse", "sheep", "goat", "frog", "owl"),
    "colours": ("red", "blue", "green", "yellow", "pink", "purple", "white", "black", "brown"),
    "fruits": ("apple", "pear", "banana", "plum", "cherry", "grape", "lemon", "peach", "mango"),
    "vegetables": ("carrot", "pea", "potato", "onion", "bean", "leek", "cabbage", "pepper"),
}


def _plural(n: int, noun: tuple[str, str]) -> str:
    return f"{number_words(n)} {noun[0] if n == 1 else noun[1]}"


def _counting() -> list[Item]:
    out: list[Item] = []
    for animal, n in _LEGS.items():
        a = _with_article(animal)
        out.append(
            (
                f"How many legs does {a} have?",
                f"{_cap(a)} has {number_words(n)} legs.",
                number_forms(n),
            )
        )
    out.append(
        ("How many legs does a snake have?", "A snake has no legs.", ("no legs", "zero", "0"))
    )
    out.append(("How many legs does a fish have?", "A fish has no legs.", ("no legs", "zero", "0")))
    for q, a, n in _FIXED_COUNTS:
        out.append((q, _cap(a.format(number_words(n))), number_forms(n)))
    # word problems: two nouns per (a, b); a result equal to an operand is left out
    for a in range(1, 7):
        for b in range(1, 5):
            first = _pick(f"gain:{a}:{b}", _NOUNS)
            second = _pick(f"gain2:{a}:{b}", [n for n in _NOUNS if n != first])
            for noun in (first, second):
                out.append(
                    (
                        f"I have {_plural(a, noun)} and get {number_words(b)} more. How many "
                        f"{noun[1]} do I have now?",
                        f"You have {_plural(a + b, noun)} now.",
                        number_forms(a + b),
                    )
                )
    for a in range(2, 10):
        for b in range(1, a):
            c = a - b
            if c == b:
                continue
            noun = _pick(f"lose:{a}:{b}", _NOUNS)
            verb = "is" if c == 1 else "are"
            out.append(
                (
                    f"There are {_plural(a, noun)} on the table and I take away "
                    f"{number_words(b)}. How many are left?",
                    f"{_cap(_plural(c, noun))} {verb} left on the table.",
                    number_forms(c),
                )
            )
            name = _pick(f"give:{a}:{b}", _NAMES)
            other = _pick(f"give-to:{a}:{b}", [n for n in _NAMES if n != name])
            noun = _pick(f"give-noun:{a}:{b}", _NOUNS)
            out.append(
                (
                    f"{name} has {_plural(a, noun)} and gives {number_words(b)} to {other}. How "
                    f"many {noun[1]} does {name} have left?",
                    f"{name} has {_plural(c, noun)} left.",
                    number_forms(c),
                )
            )
    for a in range(1, 6):
        for b in range(1, 5):
            out.append(
                (
                    f"You put {_plural(a, ('block', 'blocks'))} in the bowl, then "
                    f"{number_words(b)} more. How many blocks are in the bowl?",
                    f"There are {number_words(a + b)} blocks in the bowl.",
                    number_forms(a + b),
                )
            )
    # items in a spoken list: lengths 2..7, three lists per category and length
    for category, items in _LISTS.items():
        for n in range(2, 8):
            for k in range(3):
                pool = list(items)
                chosen = []
                for j in range(n):
                    chosen.append(
                        pool.pop(int(_pick(f"list:{category}:{n}:{k}:{j}", range(len(pool)))))
                    )
                listed = ", ".join(chosen)
                out.append(
                    (
                        f"How many {category} are in this list: {listed}?",
                        f"There are {number_words(n)} {category} in the list.",
                        number_forms(n),
                    )
                )
    return _drop_echoes(out)


# -- comparison -------------------------------------------------------------------------------
# ladders: items from least to most; (comparative up, comparative down)
_LADDERS: tuple[tuple[tuple[str, str], tuple[str, ...]], ...] = (
    (("bigger", "smaller"), ("an ant", "a mouse", "a cat", "a horse", "an elephant")),
    (("bigger", "smaller"), ("a grape", "an apple", "a melon")),
    (("bigger", "smaller"), ("a coin", "a book", "a chair", "a car", "a house", "a mountain")),
    (("heavier", "lighter"), ("a feather", "an apple", "a brick", "a car")),
    (("faster", "slower"), ("a snail", "a bicycle", "a car", "an aeroplane")),
    (("hotter", "colder"), ("ice", "boiling water", "a fire", "the sun")),
    (("taller", "shorter"), ("an ant", "a cat", "a giraffe", "a skyscraper")),
    (("longer", "shorter"), ("a second", "a minute", "an hour", "a day", "a week", "a year")),
)


def _comparison() -> list[Item]:
    out: list[Item] = []
    pairs = [(x, y) for x in range(1, 21) for y in range(x + 1, 21)]
    pairs += [(x, y) for x in range(21, 100, 7) for y in (x + 9, x + 30) if y < 100]
    for x, y in pairs:
        lo, hi = number_words(x), number_words(y)
        first, second = _pick(f"order:{x}:{y}", ((lo, hi), (hi, lo)))
        form = _pick(f"form:{x}:{y}", ("bigger", "smaller", "more", "less"))
        if form == "bigger":
            q, a, acc = (
                f"Which is bigger, {first} or {second}?",
                f"{_cap(hi)} is bigger than {lo}.",
                (f"{hi} is bigger", f"{y} is bigger"),
            )
        elif form == "smaller":
            q, a, acc = (
                f"Which is smaller, {first} or {second}?",
                f"{_cap(lo)} is smaller than {hi}.",
                (f"{lo} is smaller", f"{x} is smaller"),
            )
        else:
            true = (first == hi) == (form == "more")
            fact = (
                f"{first} is more than {second}"
                if first == hi
                else f"{first} is less than {second}"
            )
            q = f"Is {first} {form} than {second}?"
            a = f"{'Yes' if true else 'No'}, {fact}."
            acc = ("yes",) if true else ("no",)
        out.append((q, a, acc))
    for (up, down), items in _LADDERS:
        for i, small in enumerate(items):
            for big in items[i + 1 :]:
                first, second = _pick(f"ladder:{small}:{big}", ((small, big), (big, small)))
                word = _pick(f"ladder-word:{small}:{big}", (up, down))
                answer_item = big if word == up else small
                other = small if answer_item == big else big
                out.append(
                    (
                        f"Which is {word}, {first} or {second}?",
                        f"{_cap(answer_item)} is {word} than {other}.",
                        (f"{_strip_article(answer_item)} is {word}",),
                    )
                )
                asked = _pick(f"ladder-ask:{small}:{big}", (small, big))
                rest = big if asked == small else small
                true = (asked == big) == (word == up)
                truth = up if asked == big else down
                out.append(
                    (
                        f"Is {asked} {word} than {rest}?",
                        f"{'Yes' if true else 'No'}, {asked} is {truth} than {rest}.",
                        ("yes",) if true else ("no",),
                    )
                )
    return _drop_echoes(out)


def _strip_article(phrase: str) -> str:
    head, _, tail = phrase.partition(" ")
    return tail if head in _ARTICLES else phrase


# -- colours and shapes -----------------------------------------------------------------------
_COLOURS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("What colour is the sky on a clear day?", "On a clear day the sky is blue.", ("blue",)),
    ("What colour is grass?", "Grass is green.", ("green",)),
    ("What colour is fresh snow?", "Fresh snow is white.", ("white",)),
    ("What colour is a ripe banana?", "A ripe banana is yellow.", ("yellow",)),
    ("What colour is a ripe tomato?", "A ripe tomato is red.", ("red",)),
    ("What colour is coal?", "Coal is black.", ("black",)),
    ("What colour is a lemon?", "A lemon is yellow.", ("yellow",)),
    ("What colour is a carrot?", "A carrot is orange.", ("orange",)),
    ("What colour is milk?", "Milk is white.", ("white",)),
    ("What colour is a ripe strawberry?", "A ripe strawberry is red.", ("red",)),
    ("What colour is chocolate?", "Chocolate is usually brown.", ("brown",)),
    ("What colour is a polar bear?", "A polar bear is white.", ("white",)),
    ("What colour is a crow?", "A crow is black.", ("black",)),
    ("What colour is a flamingo?", "A flamingo is pink.", ("pink",)),
    ("What colour are leaves in summer?", "In summer leaves are green.", ("green",)),
    ("What colour is a pumpkin?", "A pumpkin is orange.", ("orange",)),
    ("What colour is a cucumber?", "A cucumber is green.", ("green",)),
    ("What colour is an emerald?", "An emerald is green.", ("green",)),
    ("What colour is a ruby?", "A ruby is red.", ("red",)),
    ("What colour is a panda?", "A panda is black and white.", ("black and white",)),
    ("What colour is a zebra?", "A zebra is black and white.", ("black and white",)),
    ("What colour is a tiger?", "A tiger is orange with black stripes.", ("orange",)),
    ("What colour is the sea on a sunny day?", "On a sunny day the sea looks blue.", ("blue",)),
    ("What colour is a fire engine?", "A fire engine is usually red.", ("red",)),
    ("What colour is a school bus in America?", "A school bus in America is yellow.", ("yellow",)),
    ("What colour is an elephant?", "An elephant is grey.", ("grey", "gray")),
)
_MIXES = (
    ("red", "yellow", "orange"), ("blue", "yellow", "green"), ("red", "blue", "purple"),
    ("red", "white", "pink"), ("black", "white", "grey"),
)  # fmt: skip
_RAINBOW = ("red", "orange", "yellow", "green", "blue", "indigo", "violet")
_POLYGONS = (
    ("triangle", 3), ("square", 4), ("rectangle", 4), ("pentagon", 5), ("hexagon", 6),
    ("heptagon", 7), ("octagon", 8), ("nonagon", 9), ("decagon", 10),
)  # fmt: skip
_SHAPE_OF: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("What shape is a ball?", "A ball is round, it is a sphere.", ("sphere", "round")),
    ("What shape is a coin?", "A coin is round, like a circle.", ("circle", "round")),
    ("What shape is a dice?", "A dice is a cube.", ("cube",)),
    ("What shape is an egg?", "An egg is oval.", ("oval",)),
    ("What shape is a stop sign?", "A stop sign is an octagon.", ("octagon",)),
    ("What shape is a door?", "A door is a rectangle.", ("rectangle", "rectangular")),
    ("What shape has no corners?", "A circle has no corners.", ("circle",)),
)


def _colour_shape() -> list[Item]:
    out: list[Item] = list(_COLOURS)
    for x, y, mixed in _MIXES:
        gray = ("grey", "gray") if mixed == "grey" else (mixed,)
        for a, b in ((x, y), (y, x)):
            out.append(
                (
                    f"What colour do you get when you mix {a} and {b} paint?",
                    f"Mixing {a} and {b} paint gives {mixed}.",
                    gray,
                )
            )
    out.append(
        ("How many colours are in a rainbow?", "A rainbow has seven colours.", number_forms(7))
    )
    out.append(
        (
            "What is the first colour of the rainbow?",
            "The first colour of the rainbow is red.",
            ("red",),
        )
    )
    out.append(
        (
            "What is the last colour of the rainbow?",
            "The last colour of the rainbow is violet.",
            ("violet",),
        )
    )
    for i, c in enumerate(_RAINBOW):
        if i + 1 < len(_RAINBOW):
            n = _RAINBOW[i + 1]
            out.append(
                (
                    f"Which colour comes after {c} in the rainbow?",
                    f"After {c} in the rainbow comes {n}.",
                    (n,),
                )
            )
        if i > 0:
            p = _RAINBOW[i - 1]
            out.append(
                (
                    f"Which colour comes before {c} in the rainbow?",
                    f"Before {c} in the rainbow comes {p}.",
                    (p,),
                )
            )
    out.append(
        (
            "What colour means stop at a traffic light?",
            "At a traffic light red means stop.",
            ("red",),
        )
    )
    out.append(
        (
            "What colour means go at a traffic light?",
            "At a traffic light green means go.",
            ("green",),
        )
    )
    for shape, n in _POLYGONS:
        a = _with_article(shape)
        out.append(
            (
                f"How many sides does {a} have?",
                f"{_cap(a)} has {number_words(n)} sides.",
                number_forms(n),
            )
        )
        out.append(
            (
                f"How many corners does {a} have?",
                f"{_cap(a)} has {number_words(n)} corners.",
                number_forms(n),
            )
        )
    for shape, n in _POLYGONS:
        if shape in ("square", "rectangle"):
            continue
        out.append(
            (
                f"What shape has {number_words(n)} straight sides?",
                f"{_cap(_with_article(shape))} has {number_words(n)} straight sides.",
                (shape,),
            )
        )
    out.append(
        (
            "How many corners does a circle have?",
            "A circle has no corners.",
            ("no corners", "zero", "0"),
        )
    )
    out.append(("How many faces does a cube have?", "A cube has six faces.", number_forms(6)))
    out.append(("How many edges does a cube have?", "A cube has twelve edges.", number_forms(12)))
    out.extend(_SHAPE_OF)
    return out


# -- sequences --------------------------------------------------------------------------------
DAYS = ("Monday", "Tuesday", "Wednesday", "Thursday", "Friday", "Saturday", "Sunday")
MONTHS = (
    "January", "February", "March", "April", "May", "June", "July", "August", "September",
    "October", "November", "December",
)  # fmt: skip
_SEASONS = ("spring", "summer", "autumn", "winter")
_LETTER_WORDS = (
    "apple", "ball", "cat", "dog", "egg", "fish", "goat", "hat", "ink", "jam", "kite", "lion",
    "moon", "nest", "orange", "pig", "queen", "rabbit", "sun", "tree", "umbrella", "van",
    "water", "box", "yellow", "zebra",
)  # fmt: skip
PLANETS = ("Mercury", "Venus", "Earth", "Mars", "Jupiter", "Saturn", "Uranus", "Neptune")


def _letter(i: int) -> tuple[str, tuple[str, ...]]:
    """Letter i (0-based) as said ("C, as in cat") and its accepted forms ("c", "C as in cat").

    "A" alone is an article (normalised away), so A is accepted only as "A as in apple"; X gets
    "as in box", as no common short word starts with it.
    """
    upper = chr(ord("A") + i)
    with_word = f"{upper} as in {_LETTER_WORDS[i]}"
    accepted = (with_word,) if upper == "A" else (upper.lower(), with_word)
    return f"{upper}, as in {_LETTER_WORDS[i]}", accepted


def _sequence() -> list[Item]:
    out: list[Item] = []
    for i, d in enumerate(DAYS):
        nxt, prev = DAYS[(i + 1) % 7], DAYS[i - 1]
        out.append((f"What day comes after {d}?", f"{nxt} comes after {d}.", (nxt,)))
        out.append((f"What day comes before {d}?", f"{prev} comes before {d}.", (prev,)))
        two = DAYS[(i + 2) % 7]
        out.append((f"What day is two days after {d}?", f"Two days after {d} is {two}.", (two,)))
        out.append(
            (f"Which day is between {prev} and {nxt}?", f"{d} is between {prev} and {nxt}.", (d,))
        )
    out.append(
        (
            "How many days are in a weekend?",
            "A weekend has two days, Saturday and Sunday.",
            number_forms(2),
        )
    )
    for i, m in enumerate(MONTHS):
        nxt, prev = MONTHS[(i + 1) % 12], MONTHS[i - 1]
        out.append((f"What month comes after {m}?", f"{nxt} comes after {m}.", (nxt,)))
        out.append((f"What month comes before {m}?", f"{prev} comes before {m}.", (prev,)))
        out.append(
            (
                f"What is the {ordinal_words(i + 1)} month of the year?",
                f"The {ordinal_words(i + 1)} month of the year is {m}.",
                (m,),
            )
        )
        out.append(
            (f"Which month is between {prev} and {nxt}?", f"{m} is between {prev} and {nxt}.", (m,))
        )
        out.append(
            (
                f"Which month of the year is {m}?",
                f"{m} is the {ordinal_words(i + 1)} month of the year.",
                (ordinal_words(i + 1),),
            )
        )
    for i, s in enumerate(_SEASONS):
        nxt, prev = _SEASONS[(i + 1) % 4], _SEASONS[i - 1]
        out.append((f"Which season comes after {s}?", f"{_cap(nxt)} comes after {s}.", (nxt,)))
        out.append((f"Which season comes before {s}?", f"{_cap(prev)} comes before {s}.", (prev,)))
    for n in range(0, 100):
        out.append(
            (
                f"What number comes after {number_words(n)}?",
                f"{_cap(number_words(n + 1))} comes after {number_words(n)}.",
                number_forms(n + 1),
            )
        )
    for n in range(1, 101):
        out.append(
            (
                f"What number comes before {number_words(n)}?",
                f"{_cap(number_words(n - 1))} comes before {number_words(n)}.",
                number_forms(n - 1),
            )
        )
    for n in range(1, 31):
        out.append(
            (
                f"What number is between {number_words(n - 1)} and {number_words(n + 1)}?",
                f"{_cap(number_words(n))} is between {number_words(n - 1)} and {number_words(n + 1)}.",
                number_forms(n),
            )
        )
    for step in (2, 3, 5, 10):
        for start in range(step, step * 7, step):
            seq = [start + step * k for k in range(3)]
            said = ", ".join(number_words(v) for v in seq)
            nxt = seq[-1] + step
            out.append(
                (
                    f"What number comes next: {said}?",
                    f"The next number is {number_words(nxt)}.",
                    number_forms(nxt),
                )
            )
    for i in range(26):
        said, acc = _letter(i)
        out.append(
            (
                f"What is the {ordinal_words(i + 1)} letter of the alphabet?",
                f"The {ordinal_words(i + 1)} letter of the alphabet is {said}.",
                acc,
            )
        )
        if i + 1 < 26:
            nxt, acc_n = _letter(i + 1)
            out.append(
                (
                    f"What letter comes after {chr(ord('A') + i)}?",
                    f"The letter after {chr(ord('A') + i)} is {nxt}.",
                    acc_n,
                )
            )
        if i > 0:
            prev, acc_p = _letter(i - 1)
            out.append(
                (
                    f"What letter comes before {chr(ord('A') + i)}?",
                    f"The letter before {chr(ord('A') + i)} is {prev}.",
                    acc_p,
                )
            )
    out.append(
        (
            "How many letters are in the English alphabet?",
            "The English alphabet has twenty six letters.",
            number_forms(26),
        )
    )
    return _drop_echoes(out)


# -- units ------------------------------------------------------------------------------------
# (unit, plural, per, container, container with article)
_UNIT_FACTS: tuple[tuple[str, int, str, str], ...] = (
    ("minutes", 60, "hour", "hours"),
    ("seconds", 60, "minute", "minutes"),
    ("hours", 24, "day", "days"),
    ("days", 7, "week", "weeks"),
    ("months", 12, "year", "years"),
    ("years", 10, "decade", "decades"),
    ("years", 100, "century", "centuries"),
    ("centimetres", 100, "metre", "metres"),
    ("millimetres", 10, "centimetre", "centimetres"),
    ("millimetres", 1000, "metre", "metres"),
    ("metres", 1000, "kilometre", "kilometres"),
    ("grams", 1000, "kilogram", "kilograms"),
    ("millilitres", 1000, "litre", "litres"),
    ("days", 14, "fortnight", "fortnights"),
    ("seconds", 3600, "hour", "hours"),
    ("minutes", 1440, "day", "days"),
)
_MULTIPLES = {"hour": 6, "minute": 5, "day": 4, "week": 6, "year": 5, "metre": 5, "decade": 5,
              "kilogram": 5, "kilometre": 5, "litre": 4}  # fmt: skip


def _units() -> list[Item]:
    out: list[Item] = []
    for unit, n, per, pers in _UNIT_FACTS:
        a = "an" if per == "hour" else "a"
        out.append(
            (
                f"How many {unit} are in {a} {per}?",
                f"There are {number_words(n)} {unit} in {a} {per}.",
                number_forms(n),
            )
        )
        top = _MULTIPLES.get(per, 0) if n <= 1000 else 0
        for k in range(2, top + 1):
            out.append(
                (
                    f"How many {unit} are in {number_words(k)} {pers}?",
                    f"There are {number_words(n * k)} {unit} in {number_words(k)} {pers}.",
                    number_forms(n * k),
                )
            )
    out.append(
        ("How many weeks are in a year?", "There are fifty two weeks in a year.", number_forms(52))
    )
    out.append(
        (
            "How many days are in a normal year?",
            "A normal year has three hundred and sixty five days.",
            number_forms(365),
        )
    )
    out.append(
        (
            "How many days are in a leap year?",
            "A leap year has three hundred and sixty six days.",
            number_forms(366),
        )
    )
    out.append(("How many eggs are in a dozen?", "A dozen is twelve eggs.", number_forms(12)))
    for k in range(2, 5):
        out.append(
            (
                f"How many eggs are in {number_words(k)} dozen?",
                f"{_cap(number_words(k))} dozen is {number_words(12 * k)} eggs.",
                number_forms(12 * k),
            )
        )
    out.append(("How many shoes are in a pair?", "A pair of shoes is two shoes.", number_forms(2)))
    out.append(
        (
            "How many minutes are in half an hour?",
            "There are thirty minutes in half an hour.",
            number_forms(30),
        )
    )
    out.append(
        (
            "How many minutes are in a quarter of an hour?",
            "There are fifteen minutes in a quarter of an hour.",
            number_forms(15),
        )
    )
    out.append(
        (
            "How many months are in half a year?",
            "There are six months in half a year.",
            number_forms(6),
        )
    )
    out.append(
        (
            "How many centimetres are in half a metre?",
            "There are fifty centimetres in half a metre.",
            number_forms(50),
        )
    )
    out.append(
        (
            "How many hours are in half a day?",
            "There are twelve hours in half a day.",
            number_forms(12),
        )
    )
    for m, days in zip(MONTHS, (31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31), strict=True):
        if m == "February":
            out.append(
                (
                    "How many days are in February?",
                    "February has twenty eight days, or twenty nine in a leap year.",
                    number_forms(28),
                )
            )
        else:
            out.append(
                (
                    f"How many days are in {m}?",
                    f"{m} has {number_words(days)} days.",
                    number_forms(days),
                )
            )
    return _drop_echoes(out)


# -- world facts ------------------------------------------------------------------------------
# capitals whose status is settled; (country as said, capital, more accepted forms)
_CAPITALS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("France", "Paris", ()), ("Japan", "Tokyo", ()), ("Italy", "Rome", ()),
    ("Spain", "Madrid", ()), ("Germany", "Berlin", ()), ("Canada", "Ottawa", ()),
    ("Australia", "Canberra", ()), ("China", "Beijing", ()), ("Russia", "Moscow", ()),
    ("the United Kingdom", "London", ()), ("Ireland", "Dublin", ()), ("Portugal", "Lisbon", ()),
    ("Greece", "Athens", ()), ("Norway", "Oslo", ()), ("Sweden", "Stockholm", ()),
    ("Finland", "Helsinki", ()), ("Denmark", "Copenhagen", ()), ("Poland", "Warsaw", ()),
    ("Austria", "Vienna", ()), ("Hungary", "Budapest", ()), ("the Czech Republic", "Prague", ()),
    ("Argentina", "Buenos Aires", ()), ("Peru", "Lima", ()), ("Chile", "Santiago", ()),
    ("Mexico", "Mexico City", ()), ("Kenya", "Nairobi", ()), ("Thailand", "Bangkok", ()),
    ("South Korea", "Seoul", ()), ("India", "New Delhi", ("delhi",)), ("Turkey", "Ankara", ()),
    ("Cuba", "Havana", ()), ("Belgium", "Brussels", ()), ("the Netherlands", "Amsterdam", ()),
    ("Iceland", "Reykjavik", ()), ("Brazil", "Brasilia", ()), ("Nigeria", "Abuja", ()),
    ("Vietnam", "Hanoi", ()), ("the Philippines", "Manila", ()), ("Colombia", "Bogota", ()),
    ("Venezuela", "Caracas", ()), ("Ukraine", "Kyiv", ("kiev",)), ("Pakistan", "Islamabad", ()),
    ("Iran", "Tehran", ()), ("Saudi Arabia", "Riyadh", ()), ("Morocco", "Rabat", ()),
    ("Ethiopia", "Addis Ababa", ()), ("Ghana", "Accra", ()), ("New Zealand", "Wellington", ()),
    ("the United States", "Washington, D.C.", ("washington",)), ("Switzerland", "Bern", ()),
    ("Scotland", "Edinburgh", ()), ("Wales", "Cardiff", ()), ("Nepal", "Kathmandu", ()),
    ("Jamaica", "Kingston", ()), ("Senegal", "Dakar", ()), ("Croatia", "Zagreb", ()),
    ("Serbia", "Belgrade", ()), ("Romania", "Bucharest", ()), ("Bulgaria", "Sofia", ()),
    ("Estonia", "Tallinn", ()), ("Latvia", "Riga", ()), ("Lithuania", "Vilnius", ()),
    ("Uruguay", "Montevideo", ()), ("Ecuador", "Quito", ()), ("Qatar", "Doha", ()),
    ("Iraq", "Baghdad", ()), ("Lebanon", "Beirut", ()), ("Jordan", "Amman", ()),
)  # fmt: skip
_CONTINENT_OF = {
    "France": "Europe", "Spain": "Europe", "Italy": "Europe", "Germany": "Europe",
    "Poland": "Europe", "Norway": "Europe", "Ireland": "Europe", "Greece": "Europe",
    "Portugal": "Europe", "Sweden": "Europe", "Japan": "Asia", "China": "Asia", "India": "Asia",
    "Thailand": "Asia", "Vietnam": "Asia", "South Korea": "Asia", "Pakistan": "Asia",
    "Nepal": "Asia", "Kenya": "Africa", "Nigeria": "Africa", "Ghana": "Africa",
    "Ethiopia": "Africa", "Morocco": "Africa", "Senegal": "Africa", "Brazil": "South America",
    "Argentina": "South America", "Peru": "South America", "Chile": "South America",
    "Colombia": "South America", "Ecuador": "South America", "Canada": "North America",
    "Mexico": "North America", "Cuba": "North America", "the United States": "North America",
    "New Zealand": "Oceania",
}  # fmt: skip
_BABIES = {
    "cat": "kitten", "dog": "puppy", "cow": "calf", "sheep": "lamb", "horse": "foal",
    "duck": "duckling", "frog": "tadpole", "pig": "piglet", "bear": "cub", "lion": "cub",
    "kangaroo": "joey", "goose": "gosling", "chicken": "chick", "goat": "kid", "swan": "cygnet",
    "owl": "owlet", "deer": "fawn",
}  # fmt: skip
_SOUNDS = {
    "cow": ("moo",), "dog": ("woof", "bark"), "cat": ("meow", "miaow"), "sheep": ("baa",),
    "duck": ("quack",), "pig": ("oink",), "horse": ("neigh",), "lion": ("roar",),
    "owl": ("hoot",), "snake": ("hiss",), "bee": ("buzz",), "frog": ("croak", "ribbit"),
    "donkey": ("hee haw", "bray"), "mouse": ("squeak",), "rooster": ("cock a doodle doo", "crow"),
}  # fmt: skip
_ANIMAL_FACTS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("Which animal has a trunk?", "An elephant has a trunk.", ("elephant",)),
    ("Which animal has a very long neck?", "A giraffe has a very long neck.", ("giraffe",)),
    (
        "Which animal has black and white stripes?",
        "A zebra has black and white stripes.",
        ("zebra",),
    ),
    (
        "Which animal carries its baby in a pouch?",
        "A kangaroo carries its baby in a pouch.",
        ("kangaroo",),
    ),
    (
        "Which animal is known as the king of the jungle?",
        "The lion is known as the king of the jungle.",
        ("lion",),
    ),
    ("What is the fastest land animal?", "The cheetah is the fastest land animal.", ("cheetah",)),
    ("What is the largest mammal?", "The blue whale is the largest mammal.", ("blue whale",)),
    ("What do bees make?", "Bees make honey and beeswax.", ("honey",)),
    (
        "What do caterpillars turn into?",
        "Caterpillars turn into butterflies or moths.",
        ("butterflies", "butterfly", "moths"),
    ),
    (
        "What do you call a baby frog before it has legs?",
        "A baby frog without legs is a tadpole.",
        ("tadpole",),
    ),
    ("Where do fish live?", "Fish live in water.", ("water",)),
    ("Can a penguin fly?", "No, a penguin cannot fly, but it swims very well.", ("no",)),
    ("Can an ostrich fly?", "No, an ostrich cannot fly, but it runs fast.", ("no",)),
    ("Can an eagle fly?", "Yes, an eagle can fly.", ("yes",)),
    ("Can a bat fly?", "Yes, a bat can fly.", ("yes",)),
    ("Is a whale a fish?", "No, a whale is a mammal.", ("no", "mammal")),
    ("Is a dolphin a mammal?", "Yes, a dolphin is a mammal.", ("yes",)),
    ("Is a bat a bird?", "No, a bat is a mammal.", ("no", "mammal")),
    ("Is a spider an insect?", "No, a spider is an arachnid, not an insect.", ("no", "arachnid")),
    ("Is a frog an amphibian?", "Yes, a frog is an amphibian.", ("yes",)),
    ("Is a snake a reptile?", "Yes, a snake is a reptile.", ("yes",)),
    ("Is a shark a fish?", "Yes, a shark is a fish.", ("yes",)),
)
_SCIENCE: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("What is the boiling point of water?", "Water boils at one hundred degrees Celsius at sea level.", ("one hundred degrees", "100 degrees")),
    ("What is the freezing point of water?", "Water freezes at zero degrees Celsius.", ("zero degrees", "0 degrees")),
    ("What gas do plants absorb from the air?", "Plants absorb carbon dioxide from the air.", ("carbon dioxide",)),
    ("What gas do people need to breathe?", "People need oxygen to breathe.", ("oxygen",)),
    ("What do plants need to grow?", "Plants need sunlight, water and air to grow.", ("sunlight", "light", "sun")),
    ("What is the closest star to the Earth?", "The closest star to the Earth is the Sun.", ("sun",)),
    ("Is the Sun a star?", "Yes, the Sun is a star.", ("yes",)),
    ("What is the natural satellite of the Earth called?", "The Earth's natural satellite is the Moon.", ("moon",)),
    ("What is H two O?", "H two O is the chemical formula of water.", ("water",)),
    ("What is the chemical symbol for gold?", "The chemical symbol for gold is A U.", ("a u", "au")),
    ("Which metal is liquid at room temperature?", "Mercury is a metal that is liquid at room temperature.", ("mercury",)),
    ("What is the hardest natural substance?", "Diamond is the hardest natural substance.", ("diamond",)),
    ("Which organ pumps blood through the body?", "The heart pumps blood through the body.", ("heart",)),
    ("Which organ do we think with?", "We think with the brain.", ("brain",)),
    ("What is photosynthesis?", "Photosynthesis is how plants use sunlight, water and carbon dioxide to make sugar.", ("sunlight", "light")),
    ("Why is the ocean salty?", "Rivers carry salts from rocks into the ocean, and evaporation leaves them behind.", ("salts", "salt", "minerals")),
    ("How far is the moon from the Earth?", "The moon is about three hundred and eighty four thousand kilometres away.", number_forms(384000)),
    ("What is the speed of light?", "Light travels at about three hundred thousand kilometres per second.", number_forms(300000)),
    ("What is the tallest mountain in the world?", "Mount Everest is the tallest mountain in the world.", ("everest",)),
    ("What is the largest ocean on Earth?", "The Pacific Ocean is the largest ocean on Earth.", ("pacific",)),
    ("What is the longest river in Africa?", "The Nile is the longest river in Africa.", ("nile",)),
    ("What is the largest desert in the world?", "Antarctica is the largest desert, and the Sahara is the largest hot desert.", ("antarctica", "sahara")),
    ("In which country are the pyramids of Giza?", "The pyramids of Giza are in Egypt.", ("egypt",)),
    ("What is the main language spoken in Brazil?", "The main language spoken in Brazil is Portuguese.", ("portuguese",)),
    ("What language has the most native speakers?", "Mandarin Chinese has the most native speakers.", ("mandarin", "chinese")),
    ("What is the currency of the United Kingdom?", "The currency of the United Kingdom is the pound sterling.", ("pound",)),
    ("Who wrote Romeo and Juliet?", "Romeo and Juliet was written by William Shakespeare.", ("shakespeare",)),
    ("Who painted the Mona Lisa?", "Leonardo da Vinci painted the Mona Lisa.", ("leonardo", "da vinci")),
    ("Who was the first person to walk on the moon?", "Neil Armstrong was the first person to walk on the moon.", ("armstrong",)),
    ("Who invented the telephone?", "Alexander Graham Bell is credited with inventing the telephone.", ("bell",)),
    ("Who discovered penicillin?", "Alexander Fleming discovered penicillin.", ("fleming",)),
    ("What instrument has eighty eight keys?", "The piano has eighty eight keys.", ("piano",)),
    ("What is the main ingredient of guacamole?", "The main ingredient of guacamole is avocado.", ("avocado",)),
    ("What do cows give us to drink?", "Cows give us milk.", ("milk",)),
    ("What falls from clouds when it rains?", "Water falls from the clouds as raindrops.", ("water", "raindrops", "rain drops")),
    ("What do we call frozen water?", "Frozen water is called ice.", ("ice",)),
)  # fmt: skip


def _world() -> list[Item]:
    out: list[Item] = []
    for country, capital, extra in _CAPITALS:
        acc = (capital, *extra)
        out.append(
            (f"What is the capital of {country}?", f"The capital of {country} is {capital}.", acc)
        )
    for country, capital, _ in _CAPITALS:
        name = _strip_article(country) if country.startswith("the ") else country
        if normalize_text(name) in normalize_text(capital):
            continue  # "Mexico City is the capital of which country?" would name its answer
        out.append(
            (
                f"{capital} is the capital of which country?",
                f"{capital} is the capital of {country}.",
                (name,),
            )
        )
    for country, continent in _CONTINENT_OF.items():
        out.append(
            (
                f"On which continent is {country}?",
                f"{_cap(country)} is in {continent}.",
                (continent,),
            )
        )
    for animal, baby in _BABIES.items():
        out.append(
            (
                f"What do you call a baby {animal}?",
                f"A baby {animal} is called {_with_article(baby)}.",
                (baby,),
            )
        )
    for animal, sounds in _SOUNDS.items():
        out.append(
            (
                f"What sound does {_with_article(animal)} make?",
                f"{_cap(_with_article(animal))} says {sounds[0]}.",
                sounds,
            )
        )
    out.extend(_ANIMAL_FACTS)
    for i, p in enumerate(PLANETS):
        out.append(
            (
                f"What is the {ordinal_words(i + 1)} planet from the Sun?",
                f"{p} is the {ordinal_words(i + 1)} planet from the Sun.",
                (p,),
            )
        )
        if i + 1 < len(PLANETS):
            out.append(
                (
                    f"Which planet comes after {p}, going out from the Sun?",
                    f"{PLANETS[i + 1]} comes after {p}.",
                    (PLANETS[i + 1],),
                )
            )
        if i > 0:
            out.append(
                (
                    f"Which planet comes before {p}, going out from the Sun?",
                    f"{PLANETS[i - 1]} comes before {p}.",
                    (PLANETS[i - 1],),
                )
            )
    out.append(
        (
            "Which planet is closest to the Sun?",
            "Mercury is the closest planet to the Sun.",
            ("mercury",),
        )
    )
    out.append(
        (
            "Which planet is farthest from the Sun?",
            "Neptune is the farthest planet from the Sun.",
            ("neptune",),
        )
    )
    out.append(
        (
            "What is the largest planet in our solar system?",
            "Jupiter is the largest planet in our solar system.",
            ("jupiter",),
        )
    )
    out.append(
        (
            "What is the smallest planet in our solar system?",
            "Mercury is the smallest planet in our solar system.",
            ("mercury",),
        )
    )
    out.append(
        ("Which planet is known as the red planet?", "Mars is known as the red planet.", ("mars",))
    )
    out.append(
        (
            "Which planet is famous for its bright rings?",
            "Saturn is famous for its bright rings.",
            ("saturn",),
        )
    )
    out.append(("Which planet do we live on?", "We live on the planet Earth.", ("earth",)))
    out.extend(_SCIENCE)
    return out


# -- words ------------------------------------------------------------------------------------
_OPPOSITES = (
    ("hot", "cold"), ("big", "small"), ("up", "down"), ("day", "night"), ("left", "right"),
    ("open", "closed"), ("fast", "slow"), ("wet", "dry"), ("full", "empty"), ("happy", "sad"),
    ("light", "dark"), ("loud", "quiet"), ("hard", "soft"), ("in", "out"), ("push", "pull"),
    ("early", "late"), ("first", "last"), ("top", "bottom"), ("front", "back"), ("above", "below"),
    ("inside", "outside"), ("win", "lose"), ("yes", "no"), ("black", "white"), ("rich", "poor"),
    ("clean", "dirty"), ("thick", "thin"), ("near", "far"), ("north", "south"), ("east", "west"),
)  # fmt: skip
_PLURALS = (
    ("mouse", "mice"), ("child", "children"), ("foot", "feet"), ("tooth", "teeth"),
    ("goose", "geese"), ("man", "men"), ("woman", "women"), ("person", "people"), ("ox", "oxen"),
    ("leaf", "leaves"), ("knife", "knives"), ("wolf", "wolves"), ("box", "boxes"),
    ("baby", "babies"), ("city", "cities"), ("bus", "buses"), ("half", "halves"),
    ("loaf", "loaves"), ("potato", "potatoes"), ("cactus", "cacti"),
)  # fmt: skip


#: other accepted opposites of a word with two meanings ("light": dark, or heavy)
_ALSO_OPPOSITE = {
    "light": ("heavy",), "right": ("wrong",), "lose": ("find",), "thin": ("fat",),
    "far": ("close",), "small": ("large",), "big": ("little",), "hard": ("easy",),
}  # fmt: skip


def _words() -> list[Item]:
    out: list[Item] = []
    for a, b in _OPPOSITES:
        for x, y in ((a, b), (b, a)):
            acc = (y, *_ALSO_OPPOSITE.get(x, ()))
            out.append((f"What is the opposite of {x}?", f"The opposite of {x} is {y}.", acc))
    for one, many in _PLURALS:
        out.append((f"What is the plural of {one}?", f"The plural of {one} is {many}.", (many,)))
    return out


# -- chat -------------------------------------------------------------------------------------
_CHAT: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("Can you hear me?", "Yes, I can hear you clearly.", ("yes",)),
    ("What can you do?", "I can answer your questions and move objects on the table for you.", ("answer your questions", "move objects")),
    ("Are you a robot?", "Yes, I am a robot assistant that can listen, look, speak and act.", ("yes",)),
    ("Thank you for your help.", "You are welcome. I am happy to help.", ("welcome",)),
    ("What time is it?", "I do not have a clock, but I can keep working on your task.", ("clock",)),
    ("Tell me a joke.", "Why did the robot go on holiday? It needed to recharge its batteries.", ("recharge",)),
    ("How are you today?", "I am doing well, thank you. How can I help you?", ("doing well",)),
    ("What are you doing right now?", "I am working on the task you gave me.", ("task",)),
    ("Can you tell me a fun fact about octopuses?", "Sure. An octopus has three hearts and blue blood.", ("three hearts", "3 hearts")),
    ("How do I make a cup of tea?", "Boil water, pour it over a tea bag, wait a few minutes, then remove it.", ("boil",)),
    ("Can you recommend a good habit for better sleep?", "Go to bed at the same time every night and avoid screens before sleeping.", ("same time",)),
    ("What should I do if I feel stressed?", "Take a few slow deep breaths, go for a short walk, and talk to a friend.", ("deep breaths", "walk")),
    ("Hello.", "Hello! How can I help you today?", ("help",)),
    ("Good morning.", "Good morning! What would you like me to do?", ("what would you like",)),
    ("Goodbye.", "Goodbye! Talk to you soon.", ("talk to you soon",)),
    ("What is your name?", "I am your robot assistant, you can just call me Robot.", ("robot",)),
    ("What should I call you?", "You can call me Robot.", ("robot",)),
    ("Who are you?", "I am a robot assistant that listens, looks, speaks and acts.", ("robot",)),
    ("Can you walk?", "No, I am a robot arm fixed to this table.", ("no",)),
    ("Can you fly?", "No, I am a robot arm and I stay at this table.", ("no",)),
    ("How many arms do you have?", "I have one arm with a gripper.", ("one arm", "1 arm")),
    ("Can you see?", "Yes, I see the table through my cameras.", ("yes",)),
    ("Can you pick things up?", "Yes, my gripper can pick up objects on the table.", ("yes",)),
    ("Do you get tired?", "No, I do not get tired, but my motors need power.", ("no",)),
    ("Can you understand me while you are moving?", "Yes, I keep listening while I move.", ("yes",)),
    ("Can I interrupt you while you are working?", "Yes, tell me to stop and I will stop moving.", ("yes",)),
    ("Do you like your job?", "Yes, I enjoy helping you with the objects on the table.", ("yes",)),
    ("Are you listening?", "Yes, I am listening.", ("yes",)),
    ("Please speak more slowly.", "Of course, I will speak more slowly.", ("of course",)),
    ("What do you eat?", "I do not eat, I run on electricity.", ("electricity",)),
    ("Where do you work?", "I work at this table, next to you.", ("table",)),
    ("Do you have feelings?", "No, I am a robot, but I am happy to help you.", ("no",)),
    ("Nice to meet you.", "Nice to meet you too.", ("too",)),
    ("Can you help me?", "Yes, of course. What do you need?", ("yes",)),
    ("Are you ready?", "Yes, I am ready for your next instruction.", ("yes",)),
    ("Did you hear what I said?", "Yes, I heard you.", ("yes",)),
    ("How do you know where things are?", "I look at the table with my cameras.", ("cameras", "camera")),
    ("Do you sleep at night?", "No, robots do not sleep, but I can be switched off.", ("no",)),
    ("Are you a person?", "No, I am a robot assistant.", ("no",)),
    ("Can you talk and move at the same time?", "Yes, I can speak while my arm is moving.", ("yes",)),
)  # fmt: skip

_BUILDERS = {
    "arithmetic": _arithmetic,
    "counting": _counting,
    "comparison": _comparison,
    "colour_shape": _colour_shape,
    "sequence": _sequence,
    "units": _units,
    "world": _world,
    "words": _words,
    "chat": lambda: list(_CHAT),
}


# -- the table --------------------------------------------------------------------------------
def _check_item(kind: str, q: str, a: str, accepted: tuple[str, ...]) -> None:
    where = f"QA corpus ({kind}) {q!r}"
    for field in (q, a, *accepted):
        if not field or any(c in field for c in '\t\r\n"') or field != field.strip():
            raise QACorpusError(
                f"{where}: field {field!r} is empty, padded or holds a tab, newline or quote"
            )
    if not accepted or not all(normalize_text(f) for f in accepted):
        raise QACorpusError(f"{where}: accepted forms {accepted} are empty after normalisation")
    if ACCEPTED_SEPARATOR.strip() in "".join(accepted):
        raise QACorpusError(f"{where}: an accepted form holds the separator '|'")
    if len(a.split()) > MAX_ANSWER_WORDS:
        raise QACorpusError(
            f"{where}: answer {a!r} has {len(a.split())} words, over {MAX_ANSWER_WORDS}; shorten it"
        )
    if not contains_answer(a, accepted):
        raise QACorpusError(f"{where}: answer {a!r} contains none of its accepted forms {accepted}")
    if contains_answer(q, accepted):
        raise QACorpusError(
            f"{where}: the question already contains an accepted form of {accepted}; echoing it would score"
        )


def generate() -> list[QAPair]:
    """Every QA pair, kind by kind in ``KINDS`` order; raises if a rule of the corpus breaks."""
    pairs: list[QAPair] = []
    seen: dict[str, str] = {}
    for kind in KINDS:
        for n, (q, a, accepted) in enumerate(_BUILDERS[kind](), start=1):
            _check_item(kind, q, a, accepted)
            norm = normalize_text(q)
            if norm in seen:
                raise QACorpusError(f"QA corpus: question {q!r} ({kind}) repeats {seen[norm]!r}")
            pid = f"{KIND_PREFIX[kind]}-{n:04d}"
            seen[norm] = pid
            pairs.append(QAPair(pid, kind, q, a, tuple(accepted), split_of(q)))
    have = Counter((p.kind, p.split) for p in pairs)
    missing = [(k, s) for k in KINDS for s in SPLITS if not have[k, s]]
    if missing:
        raise QACorpusError(
            f"QA corpus: kinds without questions in a split: {missing}; add questions to those kinds"
        )
    return pairs


def render_tsv(pairs: Iterable[QAPair]) -> str:
    """The ``qa.tsv`` text: a header, then one tab-separated line per pair, newline-ended."""
    lines = ["\t".join(COLUMNS)]
    for p in pairs:
        lines.append(
            "\t".join(
                (p.id, p.kind, p.question, p.answer, ACCEPTED_SEPARATOR.join(p.accepted), p.split)
            )
        )
    return "\n".join(lines) + "\n"


def write_tsv(path: str | Path) -> Path:
    """Generate the corpus and write it to ``path`` (the shipped file: ``corpus_dir()/qa.tsv``)."""
    out = Path(path)
    out.write_text(render_tsv(generate()), encoding="utf-8", newline="")
    return out


def shipped_path() -> Path:
    """``sa_moe/assets/corpus/qa.tsv``."""
    from sa_moe.plugins.text.corpus import corpus_dir

    return corpus_dir() / "qa.tsv"


# -- readers ----------------------------------------------------------------------------------
def qa_pairs(split: str | None = None) -> list[QAPair]:
    """The shipped QA pairs (``sa_moe/assets/corpus/qa.tsv``), of one split or all of them."""
    from sa_moe.plugins.text.corpus import read_table

    if split is not None:
        check_split(split)
    rows = read_table("qa")
    if rows and set(rows[0]) != set(COLUMNS):
        raise QACorpusError(
            f"qa.tsv: columns {sorted(rows[0])}, expected {list(COLUMNS)}; regenerate it with "
            "`python -m sa_moe.assets.regenerate --what qa`"
        )
    out = [
        QAPair(
            r["id"],
            r["kind"],
            r["question"],
            r["answer"],
            tuple(r["accepted"].split(ACCEPTED_SEPARATOR)),
            r["split"],
        )
        for r in rows
    ]
    return out if split is None else [p for p in out if p.split == split]


def refusal_forms() -> tuple[str, ...]:
    """The forms a rejection must contain (``refusals.txt``), for ``contains_answer``."""
    from sa_moe.plugins.text.corpus import read_lines

    return tuple(read_lines("refusals"))


def main(argv: list[str] | None = None) -> None:
    """CLI: ``python -m sa_moe.tasks.qa_corpus [--out PATH]`` writes the corpus table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="where to write (default: the shipped qa.tsv)")
    a = p.parse_args(argv)
    path = write_tsv(a.out or shipped_path())
    pairs = generate()
    counts = Counter(p.split for p in pairs)
    print(f"wrote {path}: {len(pairs)} pairs ({', '.join(f'{s} {counts[s]}' for s in SPLITS)})")


if __name__ == "__main__":
    main()
