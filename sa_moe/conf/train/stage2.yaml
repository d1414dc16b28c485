# Stage 2: join the experts in SA-MoE; LoRA (rank 256, alpha 256, dropout 0.05, q/k/v) on both
# experts over the task mixture. Paper: batch 1024, lr 4e-4, 500 steps.
stage: 2
trainable: [adapter, lora, new_token_rows]
frozen: [encoder, base]
tasks: [asr, spoken_qa, speech_manipulation, speaking_while_acting, context_vqa, defective_instruction, barge_in]
optimizer:
  name: adamw
  lr: 4.0e-4
  betas: [0.9, 0.95]
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.01
batch_size: 1024
max_steps: 500
precision: bf16
