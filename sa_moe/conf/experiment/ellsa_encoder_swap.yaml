# @package _global_
# The speech-encoder ablation: ELLSA with the streaming Mamba encoder replaced by a causal
# Transformer encoder (chunked attention + KV cache), as the paper swaps in SPEAR (a causal
# Zipformer). Everything else is ELLSA.
defaults:
  - ellsa
  - override /encoder@encoders.speech: causal_transformer

name: ellsa_encoder_swap
