# The embedded default speech output (sa_moe/plugins/speech_out/embedded.py): the paper's connector
# (Linear -> ReLU -> Linear -> LayerNorm) from the speech expert's last-layer states at the text
# positions into a small causal unit LM over the shipped 25 Hz units (sa_moe/assets/speech_units),
# a unit-to-mel decoder and streaming Griffin-Lim at 16 kHz. Untrained until stage 3
# (train=small_stage3 / stage3; weights: a stage-3 model.safetensors).
_plugin_: embedded_units
hidden_size: ${expert:speech,hidden_size}
text_vocab: ${expert:speech,vocab_size}   # the LM also embeds the chunk's text ids (null: states only, as the paper)
connector_hidden: null                    # default max(d_model, hidden_size / 2); paper 2048
lm: {d_model: 256, layers: 4, heads: 4, ff: 1024, context: 1024}
decoder_hidden: 256
decoder_context: 2                        # units before each unit the decoder sees (causal)
max_units_per_chunk: 100                  # 4 s of speech per 8-id chunk at most
n_iter: 32                                # Griffin-Lim iterations per block
temperature: 0.0                          # 0 = greedy units
seed: 0
block_seconds: ${layout.block_seconds}    # 25 units per 1 s block, 12 per 0.48 s
codebook: null                            # null: the shipped units
weights: null
_refs_: {tokenizer: tokenizers.text}
