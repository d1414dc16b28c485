# size=tiny: random-init experts small enough for CPU tests (built with sa_moe.model.Expert.from_config).
# Every checkpoint "source" an expert config names (expert/*.yaml: `source:`) has a HF config here.
# SA-MoE joins experts whose attention geometry matches: same layers, heads, KV heads, head_dim;
# hidden and MLP sizes may differ (as pi0 joins a 2048- and a 1024-wide expert).
name: tiny
dtype: float32
models:
  # Llama-3.1-8B-Instruct, shrunk: Llama-3.1 RoPE scaling kept (theta 5e5, llama3 rope_type).
  speech_llm:
    model_type: llama
    seed: 1
    vocab_size: 2048
    hidden_size: 64
    intermediate_size: 160
    num_hidden_layers: 2
    num_attention_heads: 4
    num_key_value_heads: 2
    head_dim: 16
    max_position_embeddings: 131072
    rope_parameters:
      rope_type: llama3
      rope_theta: 500000.0
      factor: 8.0
      low_freq_factor: 1.0
      high_freq_factor: 4.0
      original_max_position_embeddings: 8192
    rms_norm_eps: 1.0e-5
    tie_word_embeddings: false
  # UniVLA (Emu3-Base's text model, transformers' Emu3ForCausalLM), shrunk: rope_theta 1e6, a wider
  # hidden size than the speech expert (SA-MoE joins attention geometry only).
  univla_libero:
    model_type: emu3_text_model
    attention_dropout: 0.0   # tiny: no attention/residual dropout (HF Emu3 applies it in training)
    seed: 2
    vocab_size: 4096
    pad_token_id: 4095   # Emu3 keeps the pad id last; FAST ids fill the ids just below it
    bos_token_id: 1
    eos_token_id: 2
    hidden_size: 96
    intermediate_size: 256
    num_hidden_layers: 2
    num_attention_heads: 4
    num_key_value_heads: 2
    head_dim: 16
    max_position_embeddings: 9216
    rope_parameters:
      rope_type: default
      rope_theta: 1000000.0
    rms_norm_eps: 1.0e-5
    tie_word_embeddings: false
  # The CALVIN-specific UniVLA: same architecture as univla_libero, other weights.
  univla_calvin:
    model_type: emu3_text_model
    attention_dropout: 0.0   # tiny: no attention/residual dropout (HF Emu3 applies it in training)
    seed: 3
    vocab_size: 4096
    pad_token_id: 4095
    bos_token_id: 1
    eos_token_id: 2
    hidden_size: 96
    intermediate_size: 256
    num_hidden_layers: 2
    num_attention_heads: 4
    num_key_value_heads: 2
    head_dim: 16
    max_position_embeddings: 9216
    rope_parameters:
      rope_type: default
      rope_theta: 1000000.0
    rms_norm_eps: 1.0e-5
    tie_word_embeddings: false
# streaming speech encoder presets (sa_moe.plugins.speech): 32 wide x 2 layers
encoder_presets:
  mamba_streaming: tiny
  causal_transformer: tiny
lora_rank: 8
# the text tokenizer of the text-side expert: the embedded BPE (1173 ids < vocab 2048 above)
text_tokenizer:
  _plugin_: default_text
# the embedded default image and action tokenizers (sa_moe/assets/, python -m sa_moe.assets.regenerate)
image_tokenizer:
  _plugin_: default_vqvae   # 64 px -> 8x8 ids, codebook 256, trained on tabletop frames
action_tokenizer:
  _plugin_: default_fast    # FAST scale 10, vocab 1024, fitted on scripted tabletop chunks
vocab:
  image_offset: 1024        # codebook id i -> action-expert id 1024 + i
  fast_last_id: null        # null: pad id - 1, as ELLSA (FAST id f -> last_id - f)
