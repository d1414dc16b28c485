import numpy as np
import pytest
import torch
from transformers import Emu3VQVAE, Emu3VQVAEConfig

from sa_moe.plugins.vision import (
    Emu3ImageTokenizer,
    ImageTokenizer,
    ImageTokenizerError,
    ImageVocabMapping,
)

TINY = dict(
    codebook_size=64,
    embed_dim=4,
    latent_channels=4,
    base_channels=32,
    channel_multiplier=[1, 1, 1, 1],  # 3 downsamples: spatial factor 8, as Emu3
    num_res_blocks=1,
    attn_resolutions=[],
    temporal_downsample_factor=2,
    hidden_size=32,  # the middle block attention works at base_channels * channel_multiplier[-1]
    num_attention_heads=1,
)


@pytest.fixture(scope="module")
def tok() -> Emu3ImageTokenizer:
    torch.manual_seed(0)
    return Emu3ImageTokenizer.from_config(Emu3VQVAEConfig(**TINY))


def frames(n: int, size: int = 200) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def test_grid_and_interface(tok):
    assert isinstance(tok, ImageTokenizer)
    assert tok.spatial_factor == 8 and tok.codebook_size == 64
    assert tok.tokens_per_image(200, 200) == 625
    ids = tok.encode(frames(1))  # ELLSA's 200x200 frame
    assert ids.shape == (1, 25, 25) and ids.dtype == torch.long
    assert 0 <= ids.min() and ids.max() < 64
    small = tok.encode(frames(2, 64))
    assert small.shape == (2, 8, 8)
    img = tok.decode(small)
    assert img.shape == (2, 64, 64, 3) and img.dtype == np.uint8


def test_encode_equals_the_hf_model_on_normalised_pixels(tok):
    x = frames(1, 64)
    pixels = torch.from_numpy(x).permute(0, 3, 1, 2).float() / 255.0 * 2.0 - 1.0
    with torch.no_grad():
        ref = tok.vqvae.encode(pixels, image_sizes=torch.tensor([[64, 64]])).image_tokens[0]
    torch.testing.assert_close(tok.encode(x)[0], ref)


def test_save_and_load_local_dir(tok, tmp_path):
    tok.save_pretrained(tmp_path)
    again = Emu3ImageTokenizer.from_pretrained(tmp_path)
    x = frames(1, 64)
    torch.testing.assert_close(again.encode(x), tok.encode(x))
    with pytest.raises(ImageTokenizerError, match="config.json"):
        Emu3ImageTokenizer.from_pretrained(tmp_path / "nope")


def test_ids_map_into_expert_vocab_like_emu3(tok):
    # Emu3's tokenizer: text ids first, then "<|visual token NNNNNN|>" as one contiguous block.
    vocab = {f"t{i}": i for i in range(1000)}
    vocab.update({f"<|visual token {i:06d}|>": 1000 + i for i in range(tok.codebook_size)})
    vocab["<|extra_200|>"] = 1000 + tok.codebook_size
    m = ImageVocabMapping.from_emu3_vocab(vocab)
    assert (m.offset, m.codebook_size, m.expert_vocab_size) == (1000, 64, 1065)
    ids = tok.encode(frames(1, 64))
    expert = m.to_expert(ids)
    assert expert.min() >= 1000 and expert.max() < 1064
    torch.testing.assert_close(m.to_image(expert), ids)
    assert m.allowed_ids.tolist() == list(range(1000, 1064))
    with pytest.raises(ImageTokenizerError, match="not an image token"):
        m.to_image(torch.tensor([999]))
    vocab["<|visual token 000005|>"] = 7
    with pytest.raises(ImageTokenizerError, match="contiguous"):
        ImageVocabMapping.from_emu3_vocab(vocab)


def test_bad_inputs_name_the_problem(tok):
    with pytest.raises(ImageTokenizerError, match="multiple of the spatial factor 8"):
        tok.encode(frames(1, 60))
    with pytest.raises(ImageTokenizerError, match="uint8"):
        tok.encode(frames(1, 64).astype(np.float32))
    with pytest.raises(ImageTokenizerError, match=r"\[B, H, W, 3\]"):
        tok.encode(np.zeros((1, 3, 64, 64), dtype=np.uint8))
    with pytest.raises(ImageTokenizerError, match="outside the codebook"):
        tok.decode(torch.full((1, 2, 2), 64))


def test_default_config_has_emu3_factor():
    assert Emu3VQVAE is not None
    cfg = Emu3VQVAEConfig()
    assert 2 ** (len(cfg.channel_multiplier) - 1) == 8 and cfg.codebook_size == 32768


def test_loads_the_vq_of_a_full_emu3_checkpoint(tmp_path):
    from transformers import Emu3Config, Emu3ForConditionalGeneration

    vocab = {f"t{i}": i for i in range(100)}
    vocab.update({f"<|visual token {i:06d}|>": 100 + i for i in range(64)})
    vocab.update({"<image>": 164, "<|extra_200|>": 165})
    text = dict(
        vocab_size=167,
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=1,
        num_attention_heads=2,
        num_key_value_heads=2,
        pad_token_id=166,
        bos_token_id=0,
        eos_token_id=1,
    )
    torch.manual_seed(1)
    full = Emu3ForConditionalGeneration(
        Emu3Config(vq_config=TINY, text_config=text, vocabulary_map=vocab)
    ).eval()
    full.save_pretrained(tmp_path)
    tok = Emu3ImageTokenizer.from_pretrained(tmp_path)
    assert tok.vocab_mapping == ImageVocabMapping(100, 64, len(vocab))
    x = frames(1, 64)
    pixels = torch.from_numpy(x).permute(0, 3, 1, 2).float() / 127.5 - 1.0
    with torch.no_grad():
        ref = full.model.vqmodel.encode(pixels, image_sizes=torch.tensor([[64, 64]])).image_tokens
    torch.testing.assert_close(tok.encode(x)[0], ref[0])
    # Emu3's own mapping of codebook ids to text-vocabulary ids agrees with ours
    emu3_bpe = full.model.vocabulary_mapping.convert_img2bpe(ref[0])[:, :-1]  # drop EOL column
    torch.testing.assert_close(tok.vocab_mapping.to_expert(ref[0]), emu3_bpe.long())
