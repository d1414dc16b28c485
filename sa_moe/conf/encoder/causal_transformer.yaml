# The encoder-swap ablation's encoder (the released scripts use a causal Zipformer, "SPEAR"):
# conv subsampling + a causal Transformer with chunked attention and a KV cache.
# chunk_size 25 frames = 1 s at 25 Hz; for 0.48 s blocks use a divisor of 12, e.g. chunk_size=12.
_plugin_: causal_transformer
preset: ${size.encoder_presets.causal_transformer}
chunk_size: 25
