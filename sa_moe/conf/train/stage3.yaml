# Stage 3: connect the speech synthesizer (connector Linear(4096->2048)-ReLU-Linear(2048->896)-LayerNorm
# into the CosyVoice2 LM) end to end, the rest frozen. Needs an experiment with a `speech_output`
# (the synthesizer's issue); without one the trainer refuses the recipe. Paper: batch 256, lr 2e-4,
# 20k steps.
stage: 3
trainable: [synthesizer_connector, synthesizer]
frozen: [encoder, base, embeddings, new_token_rows, lora, adapter]
tasks: {spoken_qa: 1.0, speaking_while_acting: 1.0, context_vqa: 1.0, defective_instruction: 1.0, barge_in: 1.0}   # the mixture minus speech manipulation (no answer)
optimizer:
  name: adamw
  lr: 2.0e-4
  betas: [0.9, 0.95]
  eps: 1.0e-8
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.01
  decay: constant
  min_lr_ratio: 0.0
batch_size: 256
micro_batch_size: 8
max_steps: 20000
max_grad_norm: 1.0
precision: bf16
bucket_batches: 8
