"""Parameter kinds of a built system, LoRA from the expert configs, checkpoint round trips."""

from __future__ import annotations

import json
import warnings

import pytest
import torch

from sa_moe.build import build
from sa_moe.conf import compose
from sa_moe.train import checkpoint as ckpt
from sa_moe.train.params import (
    apply_lora_from_config,
    collect_parameters,
    optimizer_groups,
    parameter_table,
    set_trainable_kinds,
)
from sa_moe.train.recipe import Recipe, TrainConfigError

torch.set_num_threads(1)
PARTS = ("model", "tokenizers", "encoders", "modalities", "layout")


def _system(recipe: str):
    cfg = compose(["experiment=ellsa", f"train={recipe}"])
    r = Recipe.from_config(cfg.train)
    torch.manual_seed(0)
    system = build(cfg, parts=PARTS)
    apply_lora_from_config(system, cfg, r)
    return system, r


def test_stage2_trains_lora_adapter_and_new_rows_only() -> None:
    system, r = _system("stage2")
    params = set_trainable_kinds(system, r)
    kinds = {(tp.owner, tp.kind) for tp in params}
    assert kinds == {
        ("speech", "lora"),
        ("action", "lora"),
        ("speech", "new_token_rows"),
        ("action", "new_token_rows"),
        ("encoder:speech_frontend", "adapter"),
    }
    # LoRA from experts.<name>.lora: rank ${size.lora_rank} = 8 at tiny, q/k/v
    lora = [tp for tp in params if tp.kind == "lora" and tp.owner == "speech"]
    assert len(lora) == 2 * 3 * 2 and {
        tuple(tp.param.shape) for tp in lora if "lora_A" in tp.name
    } == {(8, 64)}
    for tp in params:
        if tp.kind == "new_token_rows":
            expert = system.experts[tp.owner]
            assert tp.rows.tolist() == sorted(set(expert.added_tokens.values()))
            assert tp.trained_numel == len(tp.rows) * tp.param.shape[1]
    frontend = system.encoders["speech_frontend"]
    assert frontend.encoder_frozen and not any(
        p.requires_grad for p in frontend.encoder.parameters()
    )
    every = collect_parameters(system, r.trainable)
    frozen = {tp.kind for tp in every if not tp.param.requires_grad}
    assert frozen == {"base", "encoder"}
    groups = optimizer_groups(params, 0.1)
    assert [g["weight_decay"] for g in groups] == [0.1, 0.0]
    rows = [tp.name for tp in params if tp.rows is not None]
    assert set(rows) <= set(groups[1]["names"])  # no decay on row-masked matrices
    from rich.console import Console

    console = Console(width=120, record=True)
    console.print(parameter_table(every, r.trainable))
    text = console.export_text()
    assert "new_token_rows" in text and "encoder:speech" in text and "frozen" in text


def test_tiny_trains_the_random_base_and_stage3_needs_a_synthesizer() -> None:
    system, r = _system("tiny")
    params = set_trainable_kinds(system, r)
    assert {tp.kind for tp in params} == {"base", "embeddings", "lora", "adapter"}
    assert all(tp.rows is None for tp in params)
    cfg = compose(["experiment=ellsa", "train=stage3"])
    with pytest.raises(TrainConfigError, match=r"selects no parameter.*speech_output"):
        set_trainable_kinds(system, Recipe.from_config(cfg.train))


def test_checkpoint_round_trip_holds_rows_optimizer_and_rng(tmp_path) -> None:
    system, r = _system("stage2")
    params = set_trainable_kinds(system, r)
    opt = torch.optim.AdamW(optimizer_groups(params, 0.0), lr=1e-2, betas=(0.9, 0.95))
    for _ in range(2):
        for tp in params:
            tp.param.grad = torch.randn_like(tp.param)
            if tp.rows is not None:  # what the row mask leaves
                keep = torch.zeros(tp.param.shape[0], 1)
                keep[tp.rows] = 1
                tp.param.grad *= keep
        opt.step()
    saved = {tp.name: tp.param.detach().clone() for tp in params}
    state = {
        k: {n: v.clone() for n, v in s.items() if torch.is_tensor(v)} for k, s in opt.state.items()
    }
    torch.manual_seed(123)
    expect = torch.rand(3)
    torch.manual_seed(123)
    path = ckpt.save_checkpoint(tmp_path, 2, params, opt, {"data": {}}, "a: 1\n", keep=2)
    model_file = path / "model.safetensors"
    full = sum(tp.param.numel() for tp in params)
    assert model_file.stat().st_size < 4 * full  # the rows only, not whole embedding matrices
    with torch.no_grad():  # what trains moves (the frozen rows of a matrix come from the build)
        for tp in params:
            if tp.rows is None:
                tp.param.add_(1.0)
            else:
                tp.param[tp.rows] += 1.0
    torch.manual_seed(999)
    opt2 = torch.optim.AdamW(optimizer_groups(params, 0.0), lr=1e-2, betas=(0.9, 0.95))
    loaded = ckpt.load_checkpoint(path, params, opt2)
    assert loaded.step == 2
    assert torch.equal(torch.rand(3), expect)  # RNG restored
    for tp in params:
        assert torch.equal(tp.param.detach(), saved[tp.name]), tp.name
    for p, s in opt2.state.items():
        for n, v in state[p].items():
            assert torch.equal(s[n], v), n
    assert json.loads((path / "manifest.json").read_text())["format"] == ckpt.FORMAT
    # the safetensors files hold no pickle: their header is JSON
    raw = model_file.read_bytes()
    n = int.from_bytes(raw[:8], "little")
    assert json.loads(raw[8 : 8 + n])
    # a truncated file is found by its manifest
    with open(path / "optimizer.safetensors", "r+b") as f:
        f.truncate(100)
    assert "optimizer.safetensors has 100 bytes" in ckpt.verify(path)[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert ckpt.find_checkpoint(tmp_path) is None
    assert any(issubclass(w.category, ckpt.CheckpointWarning) for w in caught)
