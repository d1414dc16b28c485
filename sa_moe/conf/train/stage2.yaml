# Stage 2: join the experts in SA-MoE; LoRA (rank 256, alpha 256, dropout 0.05, q/k/v: the experts'
# `lora:` nodes) on both experts over the task mixture (weights: episodes generated / sampled per
# task). Paper: batch 1024, lr 4e-4, 500 steps, bf16.
stage: 2
trainable: [adapter, lora, new_token_rows]
frozen: [encoder, base, embeddings]
tasks:
  asr: 1.0
  spoken_qa: 1.0
  speech_manipulation: 1.0
  speaking_while_acting: 1.0
  context_vqa: 1.0
  defective_instruction: 1.0
  barge_in: 1.0
optimizer:
  name: adamw
  lr: 4.0e-4
  betas: [0.9, 0.95]
  eps: 1.0e-8
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.01
  decay: constant
  min_lr_ratio: 0.0
batch_size: 1024
micro_batch_size: 8
max_steps: 500
max_grad_norm: 1.0
precision: bf16
bucket_batches: 8
