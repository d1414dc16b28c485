import pytest
import torch

from sa_moe.model import Expert, ExpertGeometryError, SAMoE, UnsupportedExpertError

from .conftest import tiny_config
from .reference import reference_forward

ATOL = 1e-5


@pytest.mark.parametrize("arch", ["llama", "qwen2", "mistral"])
@pytest.mark.parametrize("padding", ["none", "left", "right"])
def test_single_expert_equals_hf(experts, arch, padding):
    ex = experts[arch]
    other = experts["mistral" if arch != "mistral" else "llama"]
    model = SAMoE([other, ex])  # the expert under test is index 1: routing, not position 0
    B, T = 3, 12
    ids = torch.randint(0, min(ex.vocab_size, other.vocab_size), (B, T))
    mask = torch.ones(B, T, dtype=torch.long)
    if padding == "left":
        mask[0, :4] = 0
        mask[2, :1] = 0
    elif padding == "right":
        mask[1, -5:] = 0
    # HF derives positions from the mask only in generate(); give both the same positions
    pos = (mask.cumsum(1) - 1).clamp(min=0)
    ref = ex.hf_model(input_ids=ids, attention_mask=mask, position_ids=pos).logits
    out = model(ids, torch.ones_like(ids), position_ids=pos, attention_mask=mask)
    got = out.logits[1].view(B, T, -1)
    real = mask.bool()
    assert out.logits[0].shape == (0, other.vocab_size)
    torch.testing.assert_close(got[real], ref[real], atol=ATOL, rtol=0)
    assert torch.isfinite(got).all()  # padding rows stay finite


def ellsa_route(B, T, n_experts):
    """Route ids in the ELLSA block pattern: speech run, image run, text run, action run."""
    pattern = []
    seg = [(0, 4), (1, 5), (0, 3), (n_experts - 1, 4)]
    while len(pattern) < T:
        for e, n in seg:
            pattern += [e] * n
    r = torch.tensor(pattern[:T])
    return torch.stack([r.roll(b) for b in range(B)])


@pytest.mark.parametrize("names", [("llama", "qwen2"), ("llama", "qwen2", "mistral")])
def test_mixed_sequence_equals_every_expert_reference(experts, names):
    exs = [experts[n] for n in names]
    model = SAMoE(exs)
    B, T = 2, 23
    route = ellsa_route(B, T, len(exs))
    vocab = min(e.vocab_size for e in exs)
    ids = torch.randint(0, vocab, (B, T))
    out = model(ids, route)
    ref = reference_forward(exs, ids, route)
    for e in range(len(exs)):
        assert out.logits[e].shape[0] == int((route == e).sum())
        torch.testing.assert_close(out.logits[e], ref[e], atol=ATOL, rtol=0)


def test_mixed_sequence_with_padding_and_custom_positions(experts):
    exs = [experts["llama"], experts["qwen2"]]
    model = SAMoE(exs)
    B, T = 2, 16
    route = ellsa_route(B, T, 2)
    ids = torch.randint(0, 89, (B, T))
    mask = torch.ones(B, T, dtype=torch.long)
    mask[1, :3] = 0
    pos = torch.arange(T).expand(B, T) * 3 + 7  # shared index need not start at 0 nor be dense
    out = model(ids, route, position_ids=pos, attention_mask=mask)
    ref = reference_forward(exs, ids, route, position_ids=pos, key_mask=mask)
    real = mask.bool()
    for e in range(2):
        keep = real[route == e]
        torch.testing.assert_close(out.logits[e][keep], ref[e][keep], atol=ATOL, rtol=0)


def test_rope_is_per_expert(experts):
    """Same weights, different rope theta -> different outputs at positions > 0: each expert
    really applies its own RoPE."""
    cfg_a = tiny_config("mistral")
    cfg_b = tiny_config("mistral", rope_theta=1e6)
    a = Expert.from_config("a", cfg_a, seed=0)
    b = Expert.from_config("b", cfg_b, seed=0)
    ids = torch.randint(0, 89, (1, 8))
    la = SAMoE([a, b])(ids, torch.zeros_like(ids)).logits[0]
    lb = SAMoE([a, b])(ids, torch.ones_like(ids)).logits[1]
    torch.testing.assert_close(la[0], lb[0], atol=ATOL, rtol=0)  # position 0: no rotation
    assert (la[1:] - lb[1:]).abs().max() > 1e-3


def test_causality(experts):
    model = SAMoE([experts["llama"], experts["qwen2"]])
    route = ellsa_route(1, 20, 2)
    ids = torch.randint(0, 89, (1, 20))
    a = model(ids, route)
    ids2 = ids.clone()
    ids2[0, 15:] = (ids2[0, 15:] + 1) % 89
    b = model(ids2, route)
    for e in range(2):
        before = (route[0] == e).nonzero()[:, 0] < 15
        torch.testing.assert_close(a.logits[e][before], b.logits[e][before], atol=0, rtol=0)
        assert (a.logits[e][~before] - b.logits[e][~before]).abs().max() > 1e-4


def test_gradients_reach_only_routed_experts(experts):
    exs = [experts["llama"], experts["qwen2"], experts["mistral"]]
    model = SAMoE(exs)
    route = torch.tensor([[0, 0, 1, 1, 0, 1, 0]])
    ids = torch.randint(0, 89, route.shape)
    labels = torch.randint(0, 89, route.shape)
    out = model(ids, route, labels=labels)
    out.loss.backward()
    for e, ex in enumerate(exs):
        grads = [p.grad for p in ex.parameters()]
        touched = any(g is not None and g.abs().sum() > 0 for g in grads)
        assert touched == (e in (0, 1)), ex.name


def test_loss_is_mean_over_valid_targets(experts):
    exs = [experts["llama"], experts["qwen2"]]
    model = SAMoE(exs)
    route = torch.tensor([[0, 0, 1, 1, 1, 0]])
    ids = torch.randint(0, 89, route.shape)
    labels = torch.tensor([[5, -100, 7, 8, -100, 3]])
    out = model(ids, route, labels=labels)
    lp = [torch.log_softmax(lg, -1) for lg in out.logits]
    manual = -(lp[0][0, 5] + lp[1][0, 7] + lp[1][1, 8] + lp[0][2, 3]) / 4
    torch.testing.assert_close(out.loss, manual, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="outside its vocabulary"):
        model(ids, route, labels=torch.tensor([[5, -100, 500, 8, -100, 3]]))


def test_precomputed_embeddings_replace_placeholders(experts):
    exs = [experts["llama"], experts["qwen2"]]
    model = SAMoE(exs)
    route = torch.tensor([[0, 0, 0, 1, 1]])
    ids = torch.tensor([[3, 0, 0, 4, 5]])
    emb_mask = torch.tensor([[False, True, True, False, False]])
    vecs = torch.randn(2, exs[0].hidden_size)
    out = model(ids, route, embed_mask=emb_mask, embeds={0: vecs})
    # same as the HF model fed these input embeddings (expert 0's tokens come first)
    inp = exs[0].embed_tokens(ids[:, :3]).clone()
    inp[0, 1:3] = vecs
    ref = exs[0].hf_model(inputs_embeds=inp).logits[0]
    torch.testing.assert_close(out.logits[0], ref, atol=ATOL, rtol=0)
    with pytest.raises(ValueError, match=r"embeds\[0\] must be \[2, 64\]"):
        model(ids, route, embed_mask=emb_mask, embeds={0: vecs[:1]})
    with pytest.raises(ValueError, match="NaN"):
        model(ids, route, embed_mask=emb_mask, embeds={0: vecs * float("nan")})


def test_geometry_mismatch_names_both_experts_and_field():
    a = Expert.from_config("speech", tiny_config("llama"))
    b = Expert.from_config("action", tiny_config("llama", num_key_value_heads=4))
    with pytest.raises(
        ExpertGeometryError, match=r"'speech' and 'action' differ in num_key_value_heads \(2 vs 4\)"
    ):
        SAMoE([a, b])
    c = Expert.from_config("action", tiny_config("llama", num_hidden_layers=3))
    with pytest.raises(ExpertGeometryError, match="num_hidden_layers"):
        SAMoE([a, c])


def test_bad_inputs_are_clear(experts):
    model = SAMoE([experts["llama"], experts["qwen2"]])
    ids = torch.tensor([[1, 2, 3]])
    with pytest.raises(ValueError, match=r"expert_ids must lie in \[0, 2\)"):
        model(ids, torch.tensor([[0, 2, 0]]))
    with pytest.raises(ValueError, match="'llama': input ids \\[100\\] outside its vocabulary"):
        model(torch.tensor([[1, 100, 3]]), torch.zeros(1, 3, dtype=torch.long))


def test_unsupported_architecture_names_missing_piece():
    from transformers import GPT2Config, GPT2LMHeadModel

    with pytest.raises(UnsupportedExpertError, match="gpt2|GPT2"):
        Expert("x", GPT2LMHeadModel(GPT2Config(n_layer=1, n_embd=32, n_head=2)))


def test_from_pretrained_requires_local_dir(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a save_pretrained directory"):
        Expert.from_pretrained("speech", tmp_path / "nope")


def test_add_special_tokens_resizes_and_keeps_outputs(experts, tmp_path):
    ex = experts["llama"]
    ids = torch.randint(0, 97, (1, 6))
    before = ex.hf_model(ids).logits
    got = ex.add_special_tokens(["<|speech_start|>", "<|speech_end|>"])
    assert got == {"<|speech_start|>": 97, "<|speech_end|>": 98}
    assert ex.vocab_size == 99 and ex.lm_head.weight.shape[0] == 99
    assert ex.add_special_tokens(["<|speech_end|>"]) == {"<|speech_end|>": 98}  # idempotent
    after = ex.hf_model(ids).logits
    torch.testing.assert_close(after[..., :97], before, atol=ATOL, rtol=0)
    ex.save_pretrained(tmp_path / "re")
    again = Expert.from_pretrained("llama", tmp_path / "re")
    assert again.vocab_size == 99


def test_emu3_text_model_is_an_expert():
    from transformers import Emu3TextConfig

    cfg = Emu3TextConfig(
        vocab_size=80,
        hidden_size=64,
        intermediate_size=96,
        max_position_embeddings=128,
        pad_token_id=79,
        bos_token_id=1,
        eos_token_id=2,
        rope_parameters={"rope_type": "default", "rope_theta": 1e6},
        **{
            k: v
            for k, v in dict(
                num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2
            ).items()
        },
    )
    e = Expert.from_config("action", cfg)
    s = Expert.from_config("speech", tiny_config("llama"))
    model = SAMoE([s, e])
    ids = torch.randint(0, 80, (1, 9))
    out = model(ids, torch.ones_like(ids))
    torch.testing.assert_close(out.logits[1], e.hf_model(ids).logits[0], atol=ATOL, rtol=0)
