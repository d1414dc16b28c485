# A fitted FAST action tokenizer directory (FastActionTokenizer.save_pretrained). The released
# ones: FAST+ for LIBERO (scale 10, vocab 2048, min_token -354); CALVIN (scale 50, vocab 1024,
# min_token -158). Fit your own with sa_moe.plugins.action.fast.FastActionTokenizer.fit.
_plugin_: fast
_call_: from_pretrained
directory: ${paths.action_tokenizer}
