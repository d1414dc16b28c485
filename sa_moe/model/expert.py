"""Expert: one decoder-only Hugging Face model, taken apart through its family's architecture
adapter (``sa_moe.architectures``) into the pieces SA-MoE needs (embeddings, per-layer norms and
projections, rotary tables, final norm, LM head)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn
from transformers import AutoConfig, AutoModelForCausalLM, PretrainedConfig, PreTrainedModel

from sa_moe.architectures.base import UnsupportedExpertError

if TYPE_CHECKING:
    from sa_moe.architectures.base import Architecture

__all__ = ["Expert", "Geometry", "UnsupportedExpertError"]


@dataclass(frozen=True)
class Geometry:
    """The attention geometry that every expert of one SA-MoE model must share."""

    num_hidden_layers: int
    num_attention_heads: int
    num_key_value_heads: int
    head_dim: int


def _find_architecture(config: PretrainedConfig, where: str) -> Architecture:
    """The adapter registered for ``config.model_type`` (the one registry lookup of the core,
    made through ``sa_moe.architectures``; hand ``architecture=`` to skip it). A refusal names
    ``where`` (the expert) first."""
    from sa_moe.architectures import architecture_for

    try:
        return architecture_for(config)
    except UnsupportedExpertError as exc:
        raise type(exc)(f"{where}: {exc}") from None


def _get(module: nn.Module, dotted: str) -> Any:
    obj: Any = module
    for part in dotted.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


class Expert(nn.Module):
    """One HF decoder (Llama, Qwen2/3, Mistral, Gemma 1-3, Phi-3, OLMo2, Granite, Cohere, Emu3's
    text model, Starcoder2, SmolLM3, or any family a plugin adds an adapter for).

    The wrapped ``transformers`` causal LM keeps its own modules and state dict; the expert only
    holds references to them, so ``save_pretrained`` of ``expert.hf_model`` still works and the
    parameter names stay HF's. ``architecture`` is the family's adapter; when None it is looked
    up by ``hf_model.config.model_type`` (a family without one is refused by name).
    """

    def __init__(
        self,
        name: str,
        hf_model: PreTrainedModel,
        tokenizer: Any = None,
        *,
        architecture: Architecture | None = None,
    ) -> None:
        super().__init__()
        self.name = name
        self.hf_model = hf_model
        self.tokenizer = tokenizer
        where = f"expert {name!r} ({type(hf_model).__name__})"
        self.architecture = architecture or _find_architecture(hf_model.config, where)
        decoder = hf_model.get_decoder() if hasattr(hf_model, "get_decoder") else None
        if decoder is None or not hasattr(decoder, "layers"):
            raise UnsupportedExpertError(
                f"{where}: no decoder with `.layers` (get_decoder()); SA-MoE needs a decoder-only "
                "causal LM"
            )
        for piece, obj in (
            ("rotary embedding (decoder.rotary_emb)", getattr(decoder, "rotary_emb", None)),
            ("final norm (decoder.norm)", getattr(decoder, "norm", None)),
            ("LM head (get_output_embeddings())", hf_model.get_output_embeddings()),
            ("input embeddings (get_input_embeddings())", hf_model.get_input_embeddings()),
        ):
            if obj is None:
                raise UnsupportedExpertError(f"{where}: missing the {piece}")
        parts = self.architecture.layer_parts
        for i, layer in enumerate(decoder.layers):
            for part in parts:
                if _get(layer, part) is None:
                    raise UnsupportedExpertError(
                        f"{where}: decoder layer {i} has no `{part}`; the "
                        f"{self.architecture.family!r} adapter needs layers that expose "
                        f"{', '.join(parts)}"
                    )
        # The decoder's modules are reached through properties (not registered twice), so the
        # state dict stays exactly the HF model's under `hf_model.`.
        self.added_tokens: dict[str, int] = {}
        #: vocabulary rows of the checkpoint itself (rows past it were added by add_special_tokens)
        self.base_vocab_size = self.vocab_size

    @property
    def decoder(self) -> nn.Module:
        return self.hf_model.get_decoder()

    @property
    def layers(self) -> nn.ModuleList:
        return self.decoder.layers

    @property
    def rotary(self) -> nn.Module:
        return self.decoder.rotary_emb

    @property
    def norm(self) -> nn.Module:
        return self.decoder.norm

    # ---- construction -------------------------------------------------------------------------
    @classmethod
    def from_config(
        cls,
        name: str,
        hf_config: PretrainedConfig,
        tokenizer: Any = None,
        seed: int | None = None,
        *,
        architecture: Architecture | None = None,
    ) -> Expert:
        """Build an expert with random weights from a ``transformers`` config (tiny experts)."""
        arch = architecture or _find_architecture(hf_config, f"expert {name!r}")
        if seed is not None:
            torch.manual_seed(seed)
        hf_config._attn_implementation = arch.attn_implementation
        cls_ = arch.causal_lm_class()
        model = (
            cls_._from_config(hf_config)
            if cls_ is not None
            else AutoModelForCausalLM.from_config(hf_config)
        )
        return cls(name, model.float().eval(), tokenizer, architecture=arch)

    @classmethod
    def from_pretrained(
        cls,
        name: str,
        path: str | Path,
        *,
        tokenizer: Any = None,
        architecture: Architecture | None = None,
        **kwargs: Any,
    ) -> Expert:
        """Load an expert from a local ``save_pretrained`` directory (never from a hub).

        The family's adapter is found by the config's ``model_type`` (or given as
        ``architecture``) before any weight is read, so an unsupported family or flag fails
        fast. ``kwargs`` go to the HF ``from_pretrained`` (e.g. ``dtype=torch.bfloat16``). If the
        directory holds a tokenizer and ``tokenizer`` is None, it is loaded too.
        """
        path = Path(path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"expert {name!r}: {path} is not a save_pretrained directory (no config.json); "
                "point to a local checkpoint directory (hub downloads are not used)"
            )
        config = AutoConfig.from_pretrained(path, local_files_only=True)
        arch = architecture or _find_architecture(config, f"expert {name!r} ({path})")
        kwargs.setdefault("attn_implementation", arch.attn_implementation)
        loader = arch.causal_lm_class() or AutoModelForCausalLM
        model = loader.from_pretrained(path, config=config, local_files_only=True, **kwargs)
        if tokenizer is None and (path / "tokenizer_config.json").is_file():
            from transformers import AutoTokenizer

            tokenizer = AutoTokenizer.from_pretrained(path, local_files_only=True)
        return cls(name, model.eval(), tokenizer, architecture=arch)

    def save_pretrained(self, path: str | Path) -> None:
        """Save weights, config (and tokenizer, if any) in HF format."""
        self.hf_model.save_pretrained(path)
        if self.tokenizer is not None and hasattr(self.tokenizer, "save_pretrained"):
            self.tokenizer.save_pretrained(path)

    # ---- geometry -----------------------------------------------------------------------------
    @property
    def config(self) -> PretrainedConfig:
        return self.hf_model.config

    @property
    def hidden_size(self) -> int:
        return self.config.hidden_size

    @property
    def vocab_size(self) -> int:
        return self.hf_model.get_input_embeddings().weight.shape[0]

    @property
    def embed_tokens(self) -> nn.Embedding:
        return self.hf_model.get_input_embeddings()

    @property
    def lm_head(self) -> nn.Linear:
        """The bare LM head; use ``logits`` for the family's logits (scaling, soft-capping)."""
        return self.hf_model.get_output_embeddings()

    # ---- the family's pieces (through the adapter) --------------------------------------------
    def embed(self, ids: torch.Tensor) -> torch.Tensor:
        """ids [N] -> input vectors [N, hidden] (the family's embedding scaling included)."""
        return self.architecture.embed(self.hf_model, ids)

    def final_norm(self, h: torch.Tensor) -> torch.Tensor:
        """Last hidden states [N, hidden] -> after the decoder's final norm."""
        return self.architecture.final_norm(self.hf_model, h)

    def logits(self, h: torch.Tensor) -> torch.Tensor:
        """Final-normed hidden states [N, hidden] -> logits [N, vocab], as the HF model's."""
        return self.architecture.logits(self.hf_model, h)

    def lora_target_modules(self, targets: list[str]) -> list[str]:
        """Logical LoRA targets (q, k, v, o, mlp) -> this family's module names (Phi-3: the fused
        ``qkv_proj``); module names pass through unchanged."""
        return self.architecture.lora_targets(list(targets))

    @property
    def geometry(self) -> Geometry:
        c = self.config
        return Geometry(
            num_hidden_layers=len(self.layers),
            num_attention_heads=c.num_attention_heads,
            num_key_value_heads=getattr(c, "num_key_value_heads", None) or c.num_attention_heads,
            head_dim=getattr(c, "head_dim", None) or c.hidden_size // c.num_attention_heads,
        )

    # ---- vocabulary ---------------------------------------------------------------------------
    def add_special_tokens(self, tokens: list[str]) -> dict[str, int]:
        """Add tokens to this expert's vocabulary; returns ``{token: id}``.

        Tokens the tokenizer already has keep their id; new ones get rows appended at the end of
        the embedding matrix and LM head (initialised to the mean of the existing rows, which keeps
        the model's output distribution nearly unchanged). Their ids are recorded in
        ``added_tokens`` so that ``trainable(..., "new_token_rows")`` can train just those rows.
        """
        ids: dict[str, int] = {}
        new = [t for t in dict.fromkeys(tokens) if t not in self.added_tokens]
        if self.tokenizer is not None:
            self.tokenizer.add_tokens(new, special_tokens=True)
            for tok in new:
                ids[tok] = int(self.tokenizer.convert_tokens_to_ids(tok))
            if ids:
                self._resize(max(max(ids.values()) + 1, self.vocab_size))
        elif new:
            start = self.vocab_size
            self._resize(start + len(new))
            ids = {tok: start + i for i, tok in enumerate(new)}
        self.added_tokens.update(ids)
        return {t: self.added_tokens[t] for t in tokens}

    def _resize(self, new_size: int) -> None:
        old = self.vocab_size
        if new_size <= old:
            return
        emb = self.embed_tokens.weight
        mean_in = emb.detach().mean(0, keepdim=True)
        tied = self.lm_head.weight is emb
        self.hf_model.resize_token_embeddings(new_size, mean_resizing=False)
        # transformers swaps `.data` of the same Parameter; autograd caches the old shape in the
        # parameter's grad accumulator, so give the resized weights fresh Parameter objects.
        w = self.embed_tokens.weight
        self.embed_tokens.weight = nn.Parameter(w.detach(), requires_grad=w.requires_grad)
        if tied:
            self.lm_head.weight = self.embed_tokens.weight
        else:
            h = self.lm_head.weight
            self.lm_head.weight = nn.Parameter(h.detach(), requires_grad=h.requires_grad)
        with torch.no_grad():
            self.embed_tokens.weight[old:] = mean_in.to(self.embed_tokens.weight.dtype)
            head = self.lm_head.weight
            if head.data_ptr() != self.embed_tokens.weight.data_ptr():
                head[old:] = head[:old].mean(0, keepdim=True)
                bias = getattr(self.lm_head, "bias", None)
                if bias is not None:
                    bias[old:] = bias[:old].mean()

    def token_id(self, token: str) -> int:
        """Id of an added special token (KeyError names the known ones)."""
        try:
            return self.added_tokens[token]
        except KeyError:
            raise KeyError(
                f"expert {self.name!r} has no special token {token!r}; added: "
                f"{sorted(self.added_tokens)}; call add_special_tokens first"
            ) from None

    def extra_repr(self) -> str:
        g = self.geometry
        return (
            f"name={self.name!r}, arch={type(self.hf_model).__name__}, "
            f"adapter={type(self.architecture).__name__}, hidden={self.hidden_size}, "
            f"layers={g.num_hidden_layers}, heads={g.num_attention_heads}/{g.num_key_value_heads}, "
            f"head_dim={g.head_dim}, vocab={self.vocab_size}"
        )
