"""Speech input: espeak-ng synthesis for data, audio checks, streaming log-mel, streaming encoders."""
