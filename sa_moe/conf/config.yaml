# sa-moe primary config. Pick an experiment (no `+` needed) and a size:
#   sa-moe describe experiment=ellsa_sva size=tiny
#   sa-moe describe -m experiment=ellsa,ellsa_sva,ellsa_sta      (Hydra multirun)
#
# Convention: a config node that names a plugin carries `_plugin_: <registered name>`; its other
# keys are that plugin's parameters (`sa-moe plugins` lists the names). Only sa_moe.build.build()
# resolves those names. LLM experts (expert/*.yaml) name a checkpoint `source:` instead: a local
# directory `paths.<source>` at size=paper, a HF config `size.models.<source>` at size=tiny.
defaults:
  - _self_
  - size: tiny
  - layout: ellsa_1s
  - train: tiny          # the recipe; at size=paper pass train=stage1|stage2|stage3
  - env: tabletop
  - modality@modalities.speech: speech
  - modality@modalities.image: image
  - modality@modalities.text: text
  - modality@modalities.action: action
  - speech_output: null   # the model's voice: speech_output=embedded | espeak_cascade | cosyvoice2
  - experiment: null

# which experiment was composed (each experiment sets it)
name: null
seed: 0

# Local checkpoint directories for size=paper (save_pretrained format; nothing is downloaded).
paths:
  speech_llm: null       # Llama-3.1-8B-Instruct
  univla_libero: null    # UniVLA (Emu3-Base) fine-tuned for LIBERO
  univla_calvin: null    # UniVLA fine-tuned for CALVIN
  speech_encoder: null   # the streaming speech encoder's weights
  image_tokenizer: null  # Emu3 VQ-VAE
  action_tokenizer: null # a fitted FAST tokenizer directory
  calvin_dataset: null   # a CALVIN dataset split (env=calvin)

model:
  experts: []            # expert names in route order (route id = index); set by the experiment

experts: {}              # name -> expert/*.yaml
modalities: {}           # modality name -> modality/*.yaml (speech, image, text, action by default)
encoders: {}             # name -> encoder/*.yaml (speech: the encoder; speech_frontend: fbank + encoder + adapter)
tokenizers:              # name -> tokenizer/*.yaml
  text: ${size.text_tokenizer}
  image: ${size.image_tokenizer}
  action: ${size.action_tokenizer}
# where image and FAST ids sit in the vision/action expert's vocabulary (read by the image and
# action modalities; sa_moe.build proves all ranges of each expert disjoint)
vocab: ${size.vocab}

# the user's voice (text -> speech, for spoken scripts and data) and the model's own voice
# (`speech_output`: hidden states -> waveform per block; null until a synthesizer is trained)
voice:
  _plugin_: espeak
speech_output: null
out: null                # where a command writes (run: default runs/run/<experiment>-<time>)
checkpoint: auto         # trained weights: auto (the shipped one, else untrained) | none | DIR (a training out, step or export)
task: null               # a training/evaluation task (asr, spoken_qa, ...): data.tasks={<task>: 1.0}
split: null              # train | validation | test | unseen (default data.split)
episodes: null           # episodes to generate or evaluate (default data.episodes / eval.episodes)
seed_offset: null        # episode i of a split has seed split_start + seed_offset + i (default data/eval.seed_offset)
tasks: null              # sa-moe eval: the task plugins to run, tasks=[asr,barge_in] (default eval.tasks)

# sa-moe data generate | describe | import (see sa_moe/commands/data.py)
data:
  command: null          # set by the CLI: generate | describe | import
  path: null             # the dataset a command reads (the positional PATH)
  tasks: null            # task -> mixture weight: data.tasks={asr: 1.0, spoken_qa: 2.0}
  params: null           # task -> its parameters: data.params={context_vqa: {suites: [long]}}
  split: train
  episodes: 100
  seed_offset: 0         # episode i of a split has seed split_start + seed_offset + i
  workers: auto          # generation processes (auto: one per core)
  image_size: 64         # camera side [px] of generated episodes
  progress: true
  json: false            # describe: also print the summary as JSON
  sample: 20             # describe (with an experiment): episodes per task for token statistics
  key_map: auto          # import: auto | libero_lerobot | libero_openpi
  out_of_range: refuse   # import: actions outside the FAST tokenizer's range: refuse | report

# sa-moe train (sa_moe/commands/train.py, docs/training.md): how to run; the recipe
# (train=tiny|stage1|stage2|stage3: kinds that train, tasks, optimiser, batch, steps) merges over it
train:
  data: []               # datasets to train on: train.data=[DIR,...]; [] = generate into out/data
  val_data: []           # validation datasets; [] = generated ones get out/data_val (split=validation)
  episodes: 8            # episodes generated into out/data when train.data is empty
  val_episodes: 4        # ... and into out/data_val
  cache: auto            # auto: a TokenCache beside each dataset, built on first use | none
  init: null             # a training out or checkpoint whose weights start this run (stage 2 from 1)
  resume: auto           # auto: continue from the last complete checkpoint in out | none | DIR
  log_every: 1           # a metrics.jsonl line every N steps
  save_every: 100        # a checkpoint every N steps (and at the last)
  keep: 2                # checkpoints kept (>= 2)
  val_every: 50          # val/loss every N steps (and at the last); 0 = never
  progress: true         # the rich progress bar
  device: auto           # auto (cuda when available) | cpu | cuda[:N]
  threads: auto          # intra-op threads: auto (1 on <= 4 cores) | N
  strategy: auto         # under torchrun: auto (= ddp) | ddp | fsdp (FSDP2; DCP checkpoints)
  trust_dcp: false       # load a distributed (DCP, pickled metadata) checkpoint from outside out
  tensorboard: false     # also log every metrics line to out/tensorboard (pip install 'sa-moe[tensorboard]')
  expert: null           # stage 1: speech | action trains that expert alone (builds speech_alone / action_alone)
  history: mask          # mask: every block trained as deployed (windows in the attention mask) | drop: shorter sequences, last blocks only

# sa-moe run: a duplex session against `env` driven by a spoken script
run:
  seconds: 20              # length of the script; the episode also ends at success / step limit
  instruction_at: 0.2      # when the env's instruction is spoken (espeak-ng)
  events: []               # more utterances: [{at: 6.0, text: "What are you holding?", kind: query}]
  backend: incremental     # incremental (unified KV cache) | reprefill (the authors' way)
  context_blocks: 120      # keep at most 2 min of every segment in context (null: the layout's, speech/text forever); training episodes are shorter
  task: default            # system prompt: default | asr | qa | vqa
  temperature: 0.0         # 0 = greedy
  max_action_tokens: 64    # FAST ids decoded per block at most
  image_size: 64           # camera size fed to the image tokenizer
  actions_per_second: 10   # 10 actions per 1 s block; each held for control_hz / 10 env steps
  pace: false              # sleep so each block takes its real duration
  threads: auto            # intra-op threads: auto (1 on <= 4 cores; robust beside busy processes) | N
  progress: true
  out_dir: null            # alias of `out`

# sa-moe eval (sa_moe/commands/eval.py): test-split episodes of the tasks played live through the
# duplex session; writes out/episodes/<task>-<i>.json, out/metrics.json, out/report.md, out/plots/
eval:
  tasks: null              # eval.tasks=[asr,barge_in]; null = every task of `env` and the speech-only ones
  split: test              # (top-level split= wins)
  episodes: 10             # per task (top-level episodes= wins)
  seed_offset: 0           # episode i has seed split_start + seed_offset + i
  policy: model            # model | scripted (upper bound) | random | noop (floors)
  judge: containment       # QA/VQA scorer: containment | package.module:function(answer, accepted)
  asr_judge: null          # DIR: the ASR checkpoint that transcribes the model's voice (speech_out/*); null: none
  params: null             # task -> parameters: eval.params={context_vqa: {suites: [long]}}
  workers: auto            # episode processes (auto: one per core)
  resume: true             # continue an evaluation of the same plan in `out`
  max_seconds: null        # cap on each episode's length [s] (quick looks; null: the protocol's)
  image_size: ${run.image_size}
  backend: ${run.backend}
  context_blocks: ${run.context_blocks}
  temperature: ${run.temperature}
  max_action_tokens: ${run.max_action_tokens}
  actions_per_second: ${run.actions_per_second}
  threads: ${run.threads}
  progress: true
  plots: true              # out/plots/: rates with intervals, latency histogram, a timeline per task
  export: []               # also write from the records: [fdb] = out/fdb/, Full-Duplex-Bench's per-sample layout

# sa-moe pipeline (sa_moe/commands/pipeline.py): data -> stage 1 -> 2 -> 3 -> export -> eval in
# out/<step>, each a child `sa-moe` command, skipped when complete; out/pipeline.{json,md}
pipeline:
  steps: [data, stage1, stage2, stage3, export, eval]
  data_dir: null           # the datasets (train/, validation/); null = out/data. A sweep shares one
  tasks: {asr: 1, spoken_qa: 1, speech_manipulation: 2, speaking_while_acting: 1, context_vqa: 1, defective_instruction: 1, barge_in: 1}
  episodes: 160            # training episodes generated (the mixture above)
  val_episodes: 16         # validation episodes (0: none)
  recipes: {stage1: auto, stage2: auto, stage3: auto}   # auto: by size (tiny_stage1/tiny/tiny_stage3, small_stage*, stage*)
  max_steps: {stage1: null, stage2: null, stage3: null} # null: the recipe's
  eval_episodes: 10        # per task, test split
  eval_tasks: null         # null: every task of `env` and the speech-only ones
  progress: true

# sa-moe serve (sa_moe/serve, docs/serve.md): the live demo in the browser; the model runs with the
# run.* settings above (backend, task, temperature, image_size, context_blocks, threads, ...)
serve:
  host: 127.0.0.1          # loopback only; another address needs serve.allow_remote=true and a token
  port: 8765
  allow_remote: false      # say yes to a non-local bind (then a token is required)
  token: null              # access token (else $SA_MOE_SERVE_TOKEN; a non-local bind generates one)
  origins: []              # more page origins the WebSocket accepts: [https://demo.example.org]
  max_sessions: auto       # visitors at once (auto: what these cores hold in real time); beyond: busy
  asr: null                # DIR: the ASR checkpoint (as eval.asr_judge) that writes the mic's heard words
  grace_s: 0.3             # a block's mic samples may arrive this late; then silence fills (counted)
  max_lag_s: 2.0           # further behind the wall clock: skip blocks and say so on the page
  max_episode_seconds: 600 # an episode ends at this length (its record lives in memory)
  max_audio_seconds: 2.0   # audio per WebSocket frame at most
  max_messages_per_second: 20
  max_saves: 20            # saved episodes per visitor (out/episodes/); 0: no saving

hydra:
  job:
    chdir: false
