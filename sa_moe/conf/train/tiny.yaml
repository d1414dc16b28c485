# A CPU-sized stage-2 run for tests and the embedded default: same optimiser, tiny batch and steps.
stage: 2
trainable: [adapter, lora, new_token_rows]
frozen: [encoder, base]
tasks: [asr, spoken_qa, speech_manipulation]
optimizer:
  name: adamw
  lr: 1.0e-3
  betas: [0.9, 0.95]
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.01
batch_size: 2
max_steps: 20
precision: fp32
