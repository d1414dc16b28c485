# Stage 1 at size=small (CPU): build each expert alone (experiment=speech_alone | action_alone),
# as train/stage1.yaml, sized for 2 CPU cores (about 2.5 s per 2,048 tokens forward + backward +
# AdamW at this size, one thread: benchmarks/train_throughput.py; a speech-only episode is ~280
# rows, a manipulation episode ~1,500: `sa-moe data describe DIR experiment=X size=small`), so a
# speech_alone step of 16 episodes is ~4.5k tokens and the run about 1.5-2 hours.
# Deviation from the paper: the small experts and the speech encoder start from RANDOM weights,
# where the paper starts from Llama-3.1-8B-Instruct, a pretrained encoder and UniVLA. LoRA on a
# frozen random base would learn little, so `base` and all `embeddings` rows train too (a stand-in
# for pretraining), and so does the encoder; action_alone trains the action expert on
# text-conditioned manipulation instead of starting from UniVLA. LoRA stays on top, so export and
# the later stages see the paper's structure. Kinds: sa_moe/model/lora.py (KINDS).
stage: 1
trainable: [base, embeddings, lora, adapter, encoder]
frozen: []
tasks: {asr: 1.0, spoken_qa: 1.0}    # speech_alone; action_alone: train.tasks={speech_manipulation: 1.0}
optimizer:
  name: adamw
  lr: 1.0e-3
  betas: [0.9, 0.95]
  eps: 1.0e-8
  weight_decay: 0.0
schedule:
  name: linear_warmup
  warmup_fraction: 0.05    # a short run: 5% warm-up (paper: 1% of 40k steps)
  decay: constant
  min_lr_ratio: 0.0
batch_size: 16             # episodes per optimiser step (paper: 512)
micro_batch_size: 4        # episodes per forward (gradient accumulation up to batch_size)
max_steps: 1000            # paper: 40k
max_grad_norm: 1.0
precision: fp32            # CPU: fp32 (bf16 autocasts on CUDA only)
bucket_batches: 4
log_every: 10
val_every: 100
save_every: 250
keep: 2
