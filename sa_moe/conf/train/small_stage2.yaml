# Stage 2 at size=small (CPU): the joined SA-MoE on the task mixture, LoRA on both experts (the
# experts' `lora:` nodes: rank size.lora_rank = 16, q/k/v, dropout 0.05), as train/stage2.yaml,
# sized for 2 CPU cores: about 2.5 s per 2,048 tokens forward + backward + AdamW step for the two
# 4-layer experts on one thread (benchmarks/train_throughput.py); this mixture averages ~1,300
# rows per episode (`sa-moe data describe DIR experiment=ellsa size=small`), so a step of 8
# episodes is ~10k tokens (~12 s) and the run about 2 hours.
# Deviation from the paper: the small experts and encoder start from RANDOM weights (small_stage1
# is their only "pretraining", and a stage-2 run may start without it). LoRA on a frozen random
# base would learn little, so `base`, all `embeddings` rows, the adapter and the encoder train
# too (a stand-in for pretraining), with LoRA on top. Kinds: sa_moe/model/lora.py (KINDS).
stage: 2
trainable: [base, embeddings, lora, adapter, encoder]
frozen: []
tasks:                     # task -> mixture weight (episodes sampled per task)
  asr: 1.0
  spoken_qa: 1.0
  speech_manipulation: 2.0
  speaking_while_acting: 1.0
  context_vqa: 1.0
  defective_instruction: 0.5
  barge_in: 0.5
optimizer:
  name: adamw
  lr: 5.0e-4
  betas: [0.9, 0.95]
  eps: 1.0e-8
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.05    # a short run: 5% warm-up (paper: 1% of 500 steps)
  decay: constant
  min_lr_ratio: 0.0
batch_size: 8              # episodes per optimiser step (paper: 1024)
micro_batch_size: 2        # episodes per forward (gradient accumulation up to batch_size)
max_steps: 500             # paper: 500 steps of batch 1024
max_grad_norm: 1.0
precision: fp32            # CPU: fp32 (bf16 autocasts on CUDA only)
bucket_batches: 4
log_every: 10
val_every: 100
save_every: 100
keep: 2
