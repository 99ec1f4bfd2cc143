"""Datasets and their files."""

from fdq_core.data.dataset import ARRAY_KEYS, DatasetError, Normalizer, TransitionDataset
from fdq_core.data.hdf5 import read_hdf5, read_robomimic, write_hdf5

__all__ = [
    "ARRAY_KEYS",
    "DatasetError",
    "Normalizer",
    "TransitionDataset",
    "read_hdf5",
    "read_robomimic",
    "write_hdf5",
]
