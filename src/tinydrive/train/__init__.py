"""The train box: augmentation, schedules, the multi-seed trainer and evaluation."""

from tinydrive.train.augment import AugmentConfig, AugmentParams, apply_augment, draw_augment
from tinydrive.train.run import Run, load_run
from tinydrive.train.schedule import PRESETS, Schedule, preset
from tinydrive.train.trainer import EpochRecord, TrainConfig, Trainer, resolve_backend, train

__all__ = [
    "PRESETS",
    "AugmentConfig",
    "EpochRecord",
    "Run",
    "Schedule",
    "TrainConfig",
    "Trainer",
    "AugmentParams",
    "apply_augment",
    "draw_augment",
    "load_run",
    "preset",
    "resolve_backend",
    "train",
]
