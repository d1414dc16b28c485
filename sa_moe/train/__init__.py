"""Training: recipes, parameter groups, data order, the step loop and checkpoints.

    from sa_moe.train import Trainer
    trainer = Trainer(compose(["experiment=ellsa", "train=tiny"]), out="runs/tiny").setup()
    trainer.train()      # metrics in runs/tiny/metrics.jsonl, checkpoints in runs/tiny/checkpoints

``sa-moe train`` (``sa_moe.commands.train``) is the command line; ``docs/training.md`` the guide.
"""

from sa_moe.train.checkpoint import CheckpointError, CheckpointWarning, ResumeConfigError
from sa_moe.train.data import BatchSampler, EpisodeRef, EpisodeSet, TrainDataError, micro_batches
from sa_moe.train.loop import Trainer, TrainError, train
from sa_moe.train.params import TrainParam, collect_parameters, set_trainable_kinds
from sa_moe.train.recipe import Recipe, Schedule, TrainConfigError

__all__ = [
    "BatchSampler",
    "CheckpointError",
    "CheckpointWarning",
    "EpisodeRef",
    "EpisodeSet",
    "Recipe",
    "ResumeConfigError",
    "Schedule",
    "TrainConfigError",
    "TrainDataError",
    "TrainError",
    "TrainParam",
    "Trainer",
    "collect_parameters",
    "micro_batches",
    "set_trainable_kinds",
    "train",
]
