import torch

from sa_moe.model import SAMoE, apply_lora, parameter_groups, set_trainable


def test_zero_init_lora_equals_base_and_groups_freeze(experts):
    a, b = experts["llama"], experts["qwen2"]
    model = SAMoE([a, b])
    ids = torch.randint(0, 89, (1, 10))
    route = torch.tensor([[0, 0, 0, 1, 1, 0, 1, 1, 0, 1]])
    base = model(ids, route)
    apply_lora(a, r=4, alpha=8, target_modules=["q_proj", "k_proj", "v_proj"])
    apply_lora(b, r=2, alpha=2, target_modules=["q_proj", "v_proj"])
    lora = model(ids, route)
    for e in range(2):
        torch.testing.assert_close(lora.logits[e], base.logits[e], atol=1e-6, rtol=0)
    groups = parameter_groups(model)
    assert len(groups[("llama", "lora")]) == 2 * 3 * 2  # layers x targets x (A, B)
    assert len(groups[("qwen2", "lora")]) == 2 * 2 * 2
    new = a.add_special_tokens(["<|x|>", "<|y|>"])
    n = set_trainable(model, {"llama": ["lora", "new_token_rows"], "qwen2": ["lora"]})
    assert n > 0
    labels = torch.randint(0, 89, (1, 10))
    model(ids, route, labels=labels).loss.backward()
    for (name, kind), params in groups.items():
        for p in params:
            if kind == "lora":
                assert p.requires_grad
            elif kind == "base":
                assert p.grad is None, (name, kind)
    emb = a.embed_tokens.weight.grad
    rows = sorted(new.values())
    # only the added rows get gradient
    assert emb[: rows[0]].abs().sum() == 0
    # B matrices got gradients (A's gradient is zero while B == 0, as LoRA's init implies)
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in groups[("llama", "lora")])
