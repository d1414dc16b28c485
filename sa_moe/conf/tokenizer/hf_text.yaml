# Any local Hugging Face tokenizer directory, by default the speech expert's (Llama-3.1's).
_plugin_: hf_text
directory: ${paths.speech_llm}
