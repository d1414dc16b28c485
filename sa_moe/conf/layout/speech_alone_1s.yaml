# The speech expert alone (stage 1: ASR and spoken QA): the 1 s block's speech in and text out.
name: speech_alone_1s
block_seconds: 1.0
mode: speech_only
experts: [speech]
prompt: {modality: prompt, io: input, expert: speech}
segments:
  - {name: speech_in, modality: speech, io: input, budget: 5, history: null, fill: empty, expert: speech}
  - {name: text_out, modality: text, io: output, budget: 8, history: null, fill: silence, expert: speech}
