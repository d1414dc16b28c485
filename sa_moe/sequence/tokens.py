"""Special tokens of the time-block format, and the ids they get in each expert's vocabulary.

The paper names the boundary tokens ``<bos>``/``<eos>`` (speech), ``<boi>``/``<eoi>``,
``<bot>``/``<eot>``, ``<boa>``/``<eoa>``, ``<bop>``/``<eop>`` and the marker ``<silence>``.
``<bos>``/``<eos>`` are also what every LLM calls its begin/end-of-sequence token, so the
internal names below are namespaced with ``<|...|>`` and spelled out (``<|speech_start|>``);
``PAPER_NAMES`` maps them back for reports and for reading the paper side by side.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from sa_moe.errors import SaMoeError

SPEECH_START = "<|speech_start|>"
SPEECH_END = "<|speech_end|>"
IMAGE_START = "<|image_start|>"
IMAGE_END = "<|image_end|>"
TEXT_START = "<|text_start|>"
TEXT_END = "<|text_end|>"
SILENCE = "<|silence|>"
ACTION_START = "<|action_start|>"
ACTION_END = "<|action_end|>"
PROMPT_START = "<|prompt_start|>"
PROMPT_END = "<|prompt_end|>"

#: internal name -> the paper's name.
PAPER_NAMES: dict[str, str] = {
    SPEECH_START: "<bos>",
    SPEECH_END: "<eos>",
    IMAGE_START: "<boi>",
    IMAGE_END: "<eoi>",
    TEXT_START: "<bot>",
    TEXT_END: "<eot>",
    SILENCE: "<silence>",
    ACTION_START: "<boa>",
    ACTION_END: "<eoa>",
    PROMPT_START: "<bop>",
    PROMPT_END: "<eop>",
}

#: the paper's name -> internal name.
FROM_PAPER_NAME: dict[str, str] = {v: k for k, v in PAPER_NAMES.items()}

ALL_SPECIAL_TOKENS: tuple[str, ...] = tuple(PAPER_NAMES)


class SpecialTokenError(SaMoeError, KeyError):
    """A special token (or its id) that the expert it was asked of does not have."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly.
        return str(self.args[0]) if self.args else ""


@runtime_checkable
class SupportsSpecialTokens(Protocol):
    """What ``TimeBlockLayout.attach`` needs of an expert: ``sa_moe.model.Expert`` has it."""

    def add_special_tokens(self, tokens: list[str]) -> dict[str, int]:
        """Add tokens to the vocabulary (or find them) and return ``{token: id}``."""


@dataclass(frozen=True)
class SpecialTokenIds:
    """Ids of the layout's special tokens in each expert's vocabulary.

    ``by_expert[expert_name][token] -> id``. Built by ``TimeBlockLayout.attach``; the builder, the
    modalities and the runtime read ids from here, never from a tokenizer.
    """

    by_expert: Mapping[str, Mapping[str, int]]
    _reverse: dict[str, dict[int, str]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        reverse: dict[str, dict[int, str]] = {}
        for expert, table in self.by_expert.items():
            seen: dict[int, str] = {}
            for token, idx in table.items():
                if not isinstance(idx, int) or idx < 0:
                    raise SpecialTokenError(
                        f"SpecialTokenIds: expert {expert!r} gave token {token!r} the id {idx!r}; "
                        "ids must be non-negative ints"
                    )
                if idx in seen:
                    raise SpecialTokenError(
                        f"SpecialTokenIds: expert {expert!r} maps both {seen[idx]!r} and "
                        f"{token!r} to id {idx}; each special token needs its own id (does the "
                        "expert's tokenizer already use one of these names for something else?)"
                    )
                seen[idx] = token
            reverse[expert] = seen
        object.__setattr__(self, "_reverse", reverse)

    def id(self, expert: str, token: str) -> int:
        """Id of ``token`` in ``expert``'s vocabulary (SpecialTokenError names what exists)."""
        table = self._table(expert)
        if token not in table:
            raise SpecialTokenError(
                f"expert {expert!r} has no special token {token!r} (it has "
                f"{sorted(table)}); the layout routes that token to another expert, or "
                "attach() was called with a different layout"
            )
        return table[token]

    def token(self, expert: str, token_id: int) -> str | None:
        """The special token with id ``token_id`` in ``expert``'s vocabulary, or None."""
        self._table(expert)
        return self._reverse[expert].get(int(token_id))

    def ids(self, expert: str) -> dict[str, int]:
        """``{token: id}`` of one expert."""
        return dict(self._table(expert))

    @property
    def experts(self) -> tuple[str, ...]:
        """Expert names with a table."""
        return tuple(self.by_expert)

    def _table(self, expert: str) -> Mapping[str, int]:
        if expert not in self.by_expert:
            raise SpecialTokenError(
                f"no special-token ids for expert {expert!r} (known: {sorted(self.by_expert)}); "
                "attach the layout to every expert it names"
            )
        return self.by_expert[expert]
