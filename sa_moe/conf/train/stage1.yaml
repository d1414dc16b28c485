# Stage 1: build each expert alone (the single-expert experiments: experiment=speech_alone |
# action_alone). Speech expert: the encoder frozen (its outputs cached), the adapter + LoRA train
# on ASR and spoken QA; the action expert is UniVLA as released. Paper: batch 512, lr 2e-4, 40k
# steps, bf16. Kinds: sa_moe/model/lora.py (KINDS); LoRA per expert from expert/*.yaml `lora:`.
stage: 1
trainable: [adapter, lora, new_token_rows]
frozen: [encoder, base, embeddings]
tasks: {asr: 1.0, spoken_qa: 1.0}
optimizer:
  name: adamw
  lr: 2.0e-4
  betas: [0.9, 0.95]
  eps: 1.0e-8
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.01
  decay: constant          # constant | linear (to min_lr_ratio * lr at max_steps)
  min_lr_ratio: 0.0
batch_size: 512            # episodes per optimiser step
micro_batch_size: 8        # episodes per forward (gradient accumulation up to batch_size)
max_steps: 40000
max_grad_norm: 1.0
precision: bf16            # bf16 autocast on CUDA; fp32 on CPU
bucket_batches: 8          # batches sorted by (mode, length) together
