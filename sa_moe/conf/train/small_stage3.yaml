# Stage 3 at size=small (CPU): the speech synthesizer (connector + its LM) end to end, the rest
# frozen, as train/stage3.yaml (needs an experiment with a `speech_output`), sized for 2 CPU cores.
# `base` stays frozen here: the experts' random base was trained in small_stage1/small_stage2
# (their stand-in for pretraining); the synthesizer starts from random weights at small size and
# trains whole (its stand-in for CosyVoice2's pretraining). Kinds: sa_moe/model/lora.py (KINDS).
stage: 3
trainable: [synthesizer_connector, synthesizer]
frozen: [encoder, base, embeddings, new_token_rows, lora, adapter]
tasks: {spoken_qa: 1.0, speaking_while_acting: 1.0, context_vqa: 1.0, defective_instruction: 1.0, barge_in: 1.0}   # every task that speaks an answer
optimizer:
  name: adamw
  lr: 5.0e-4
  betas: [0.9, 0.95]
  eps: 1.0e-8
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.05    # a short run: 5% warm-up (paper: 1% of 20k steps)
  decay: constant
  min_lr_ratio: 0.0
batch_size: 16             # episodes per optimiser step (paper: 256)
micro_batch_size: 8        # episodes per forward (the experts run without gradients)
max_steps: 1000            # paper: 20k
max_grad_norm: 1.0
precision: fp32            # CPU: fp32 (bf16 autocasts on CUDA only)
bucket_batches: 4
log_every: 10
val_every: 100
save_every: 200
keep: 2
