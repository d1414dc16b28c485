# Stage 1: build each expert alone. Speech expert: encoder frozen, connector + LoRA train
# (ASR and spoken QA); the action expert is UniVLA as released. Paper: batch 512, lr 2e-4, 40k steps.
stage: 1
trainable: [adapter, lora, new_token_rows]
frozen: [encoder, base]
optimizer:
  name: adamw
  lr: 2.0e-4
  betas: [0.9, 0.95]
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.01
batch_size: 512
max_steps: 40000
precision: bf16
