# The paper's streaming speech encoder: conv subsampling 100 -> 25 Hz, then a Mamba stack
# (paper: 32 blocks, d=2048), stateful across time blocks. Preset by size (tiny | paper).
_plugin_: mamba_streaming
preset: ${size.encoder_presets.mamba_streaming}
