# Stage 3: connect the speech synthesizer (connector Linear(4096->2048)-ReLU-Linear(2048->896)-LayerNorm
# into the CosyVoice2 LM) end to end. Paper: batch 256, lr 2e-4, 20k steps.
stage: 3
trainable: [synthesizer_connector, synthesizer]
frozen: [encoder, base, lora, adapter]
optimizer:
  name: adamw
  lr: 2.0e-4
  betas: [0.9, 0.95]
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.01
batch_size: 256
max_steps: 20000
precision: bf16
