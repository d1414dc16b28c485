# size=paper: the paper's experts, loaded from LOCAL save_pretrained directories (never a hub).
# Pass them on the command line, e.g.
#   sa-moe describe experiment=ellsa size=paper paths.speech_llm=/ckpt/Llama-3.1-8B-Instruct \
#       paths.univla_libero=/ckpt/UniVLA-LIBERO
# A missing or wrong path is an error naming the expert, the `paths.` key and what belongs there.
name: paper
dtype: bfloat16
models: {}
# the paper's Mamba encoder (32 x 2048); the causal Transformer's largest preset (24 x 1024)
encoder_presets:
  mamba_streaming: paper
  causal_transformer: large
lora_rank: 256
# the text tokenizer of the text-side expert: the speech LLM's own (Llama-3.1)
text_tokenizer:
  _plugin_: hf_text
  directory: ${paths.speech_llm}
# Emu3's VQ-VAE and a fitted FAST tokenizer, from local directories
image_tokenizer:
  _plugin_: emu3_vq
  _call_: from_pretrained
  directory: ${paths.image_tokenizer}
action_tokenizer:
  _plugin_: fast
  _call_: from_pretrained
  directory: ${paths.action_tokenizer}
vocab:
  image_offset: null        # null: Emu3's <|visual token NNNNNN|> block in the expert's tokenizer
  fast_last_id: null        # null: pad id - 1 (FAST+ fills the ids just below the pad id)
