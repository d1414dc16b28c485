"""Episode datasets: the recorded-episode model, LeRobot-format storage, load-time cutting into
time blocks, the tokenized cache, generation and import (``sa-moe data``)."""

from sa_moe.data.episode import Answer, EpisodeError, RecordedEpisode, Speech

__all__ = ["Answer", "EpisodeError", "RecordedEpisode", "Speech"]
