# 6-axis force/torque at 100 Hz -> 4 embeddings per time block, in the touch expert's width.
_plugin_: force_mlp
channels: 6
rate_hz: 100.0
block_seconds: ${layout.block_seconds}
embeddings_per_block: 4
hidden: 64
out_dim: ${expert:touch,hidden_size}
