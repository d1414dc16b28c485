# The paper-size slot (sa_moe/plugins/speech_out/cosyvoice.py): the paper's connector
# (Linear(hidden -> 2048) -> ReLU -> Linear(2048 -> LM width) -> LayerNorm) into a Qwen2-architecture
# speech-token LM, then flow matching and a vocoder, each from a local directory (nothing is
# downloaded): speech_output.lm_dir=DIR speech_output.flow_dir=DIR speech_output.vocoder_dir=DIR.
_plugin_: cosyvoice2
hidden_size: ${expert:speech,hidden_size}
lm_dir: ???              # a Qwen2 save_pretrained directory: speech tokens + <bou> + <eoc>
flow_dir: ???            # config.json {"architecture": ...} + model.safetensors
vocoder_dir: ???
connector_hidden: 2048
token_rate: 25.0         # 25 speech tokens per second: 25 per 1 s block, 12 per 0.48 s
sample_rate: 24000
max_tokens_per_chunk: 100
block_seconds: ${layout.block_seconds}
dtype: float32
